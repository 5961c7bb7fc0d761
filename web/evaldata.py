"""The evaluation runs the viewer shows: `vaic eval run` folders (results.json + the
per-episode rollout and reference motion files) and, read-only, the results service's
database (each done job's output folder).

An `EvalRun` is one results document with the folder its relative paths are under; its
`episodes` are `EpisodeRow`s with the keys the episode browser groups by: job, policy
(the method's name), suite (the suite's name, or the category for a plain run; a suite's
episodes also name their category), motion (clip) and episode index. Nothing here draws.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from hoidata.errors import InputError, VaicError


@dataclasses.dataclass(frozen=True)
class EpisodeRow:
    """One episode of an evaluation run (a row of results.json's `episodes`)."""

    job: str
    """The run: its folder's name, or `job <id>` for a service job."""
    policy: str
    """The method's name (results.json `method`)."""
    suite: str
    """The suite's name, or '-' for a plain `vaic eval run`."""
    category: str
    clip: str
    episode: int
    success: bool
    ended_by: str
    steps: int
    duration_s: float
    rollout: Path | None
    """The rollout motion file (absolute), or None where the run has no files."""
    reference: Path | None
    row: dict[str, Any]
    """The raw row (metrics and the measured success quantities)."""

    @property
    def key(self) -> str:
        """A label that names the episode uniquely among the runs shown."""
        return f"{self.job} · {self.policy} · {self.category} · {self.clip} · #{self.episode}"

    @property
    def motion_key(self) -> tuple[str, str, int]:
        """What two policies' episodes share when they ran the same motion."""
        return (self.category, self.clip, self.episode)


@dataclasses.dataclass(frozen=True)
class EvalRun:
    """One evaluation: its results document and where its files are."""

    job: str
    folder: Path | None
    doc: dict[str, Any]
    episodes: tuple[EpisodeRow, ...]

    @property
    def method(self) -> str:
        return str(self.doc.get("method", "?"))

    @property
    def suite(self) -> str:
        s = self.doc.get("suite")
        return str(s["name"]) if isinstance(s, dict) and s.get("name") else "-"


def _rows(job: str, folder: Path | None, doc: dict) -> tuple[EpisodeRow, ...]:
    suite = doc.get("suite")
    suite_name = str(suite["name"]) if isinstance(suite, dict) and suite.get("name") else "-"
    out = []
    for i, r in enumerate(doc.get("episodes", ())):
        if not isinstance(r, dict):
            raise InputError(f"episode {i} is not an object", field="episodes")

        def path(key: str, r: dict = r) -> Path | None:
            rel = r.get(key)
            if folder is None or not rel:
                return None
            return folder / str(rel)

        out.append(
            EpisodeRow(
                job=job,
                policy=str(r.get("method", doc.get("method", "?"))),
                suite=suite_name,
                category=str(r.get("category", "?")),
                clip=str(r.get("clip", "?")),
                episode=int(r.get("episode", 0)),
                success=bool(r.get("success", False)),
                ended_by=str(r.get("ended_by", "?")),
                steps=int(r.get("steps", 0)),
                duration_s=float(r.get("duration_s", math.nan)),
                rollout=path("rollout"),
                reference=path("reference"),
                row=r,
            )
        )
    return tuple(out)


def is_eval_folder(path: str | Path) -> bool:
    """Whether `path` is a folder holding a `vaic eval run` results.json."""
    from eval.run import RESULTS_FILE

    p = Path(path)
    return p.is_dir() and (p / RESULTS_FILE).is_file()


def load_eval_run(folder: str | Path, job: str | None = None) -> EvalRun:
    """The run in `folder` (its results.json, read by eval's reader); InputError naming the
    file where it is not one."""
    from eval.run import load_results

    folder = Path(folder).resolve()
    doc = load_results(folder)
    name = job or folder.name
    try:
        rows = _rows(name, folder, doc)
    except (TypeError, ValueError) as exc:
        raise InputError(f"bad episode rows: {exc}", path=folder / "results.json") from None
    return EvalRun(job=name, folder=folder, doc=doc, episodes=rows)


def load_db_runs(url: str) -> list[EvalRun]:
    """The done evaluation jobs of the results service's database at `url`, read-only:
    each job whose output folder holds a results.json is read from there (episodes and
    files); a job without one shows its stored aggregates only."""
    from sqlalchemy import select
    from sqlalchemy.orm import Session

    from eval.service.db import Job, Result

    engine = _readonly_engine(url)
    runs: list[EvalRun] = []
    try:
        with Session(engine) as session:
            jobs = session.scalars(select(Job).where(Job.status == "done").order_by(Job.id)).all()
            results = session.scalars(select(Result).order_by(Result.id)).all()
            by_job: dict[int, list] = {}
            for res in results:
                by_job.setdefault(res.job_id, []).append(res)
            for job in jobs:
                name = f"job {job.id}"
                outs = {r.out for r in by_job.get(job.id, ()) if r.out}
                result_out = job.result.get("out") if isinstance(job.result, dict) else None
                if result_out:
                    outs.add(result_out)
                folder = next((Path(o) for o in sorted(outs) if is_eval_folder(o)), None)
                if folder is not None:
                    runs.append(load_eval_run(folder, job=name))
                    continue
                rows = by_job.get(job.id, ())
                if not rows:
                    continue
                doc = {
                    "method": rows[0].method,
                    "suite": {"name": rows[0].suite} if rows[0].suite else None,
                    "aggregates": {r.category: _aggregate_of(r) for r in rows},
                    "episodes": [],
                }
                runs.append(EvalRun(job=name, folder=None, doc=doc, episodes=()))
    except VaicError:
        raise
    except Exception as exc:  # sqlalchemy errors: a clear message naming the URL
        raise InputError(
            f"cannot read the results database: {type(exc).__name__}: {exc}", field="--db"
        ) from None
    finally:
        engine.dispose()
    return runs


def _aggregate_of(result) -> dict:
    metrics = result.metrics or {}
    return {
        "episodes": result.episodes,
        "successes": round((result.success_rate or 0.0) * result.episodes),
        "SR": result.success_rate,
        "metrics": metrics.get("metrics", metrics) if isinstance(metrics, dict) else {},
    }


def _readonly_engine(url: str):
    """An engine that cannot write: SQLite opened with mode=ro, PostgreSQL sessions in
    read-only transactions."""
    from sqlalchemy import create_engine, event

    from eval.service.db import parse_db_url
    from hoidata.errors import ConfigError

    parsed = parse_db_url(url)
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        db = parsed.database
        if not db or db == ":memory:" or not Path(db).is_file():
            raise ConfigError(f"--db {url!r}: no such database file")
        uri = f"file:{Path(db).resolve()}?mode=ro"
        return create_engine(
            "sqlite://", creator=lambda: __import__("sqlite3").connect(uri, uri=True)
        )
    if backend == "postgresql":
        if parsed.drivername == "postgresql":
            parsed = parsed.set(drivername="postgresql+psycopg")
        engine = create_engine(parsed, pool_pre_ping=True)

        @event.listens_for(engine, "connect")
        def _readonly(dbapi_conn, _record):
            cur = dbapi_conn.cursor()
            cur.execute("SET SESSION CHARACTERISTICS AS TRANSACTION READ ONLY")
            cur.close()
            dbapi_conn.commit()

        return engine
    raise ConfigError(f"--db {url!r}: only sqlite and postgresql databases are supported")


@dataclasses.dataclass(frozen=True)
class EpisodeIndex:
    """Every episode of the runs shown, with the choices of the browser's dropdowns."""

    runs: tuple[EvalRun, ...]

    @property
    def episodes(self) -> tuple[EpisodeRow, ...]:
        return tuple(e for r in self.runs for e in r.episodes)

    def choices(self, **fixed: str) -> dict[str, list[str]]:
        """For each level (job, policy, suite, motion, episode) the values among the
        episodes that match the levels fixed before it."""
        levels = ("job", "policy", "suite", "motion", "episode")
        out: dict[str, list[str]] = {}
        eps = list(self.episodes)
        for level in levels:
            values = sorted({level_value(e, level) for e in eps}, key=_natural)
            out[level] = values
            want = fixed.get(level)
            if want is not None and want in values:
                eps = [e for e in eps if level_value(e, level) == want]
            elif values:
                eps = [e for e in eps if level_value(e, level) == values[0]]
        return out

    def find(self, job: str, policy: str, suite: str, motion: str, episode: str) -> EpisodeRow:
        for e in self.episodes:
            if (
                level_value(e, "job"),
                e.policy,
                level_value(e, "suite"),
                level_value(e, "motion"),
                level_value(e, "episode"),
            ) == (job, policy, suite, motion, episode):
                return e
        raise VaicError(f"no episode {job} / {policy} / {suite} / {motion} / {episode}")

    def by_key(self, key: str) -> EpisodeRow:
        for e in self.episodes:
            if e.key == key:
                return e
        raise VaicError(f"no episode '{key}'")

    def same_motion(self, ep: EpisodeRow) -> list[EpisodeRow]:
        """The other policies' (or runs') episodes of the same motion and episode index."""
        return [
            e
            for e in self.episodes
            if e.motion_key == ep.motion_key and (e.job, e.policy) != (ep.job, ep.policy)
        ]


def level_value(e: EpisodeRow, level: str) -> str:
    if level == "suite":  # a plain run: its category; a suite: suite/category
        return e.category if e.suite == "-" else f"{e.suite}/{e.category}"
    if level == "motion":
        return e.clip
    if level == "episode":
        return str(e.episode)
    return str(getattr(e, level))


def _natural(s: str):
    return (len(s), s) if s.isdigit() else (0, s)


def load_runs(folders: Sequence[str | Path] = (), db_url: str | None = None) -> EpisodeIndex:
    """The runs of eval folders and / or a results database."""
    runs: list[EvalRun] = [load_eval_run(f) for f in folders]
    if db_url:
        runs += load_db_runs(db_url)
    names = [r.job for r in runs]
    if len(set(names)) != len(names):  # two folders of one name: use their paths
        runs = [
            dataclasses.replace(
                r,
                episodes=tuple(dataclasses.replace(e, job=str(r.folder)) for e in r.episodes),
                job=str(r.folder),
            )
            if names.count(r.job) > 1 and r.folder is not None
            else r
            for r in runs
        ]
    return EpisodeIndex(runs=tuple(runs))


def eval_folders_of(paths: Iterable[str | Path]) -> list[Path]:
    """The paths that are eval folders (results.json inside)."""
    return [Path(p) for p in paths if is_eval_folder(p)]
