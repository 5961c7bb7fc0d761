"""`vaic eval run|table|worker`: evaluation jobs, their tables, and the results service's
worker (docs/eval.md, docs/service.md)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Literal

import tyro

from hoidata.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class EvalCommand:
    """Evaluate policies the way the paper does. `run` rolls a policy out on motions (or a
    named --suite) and writes OUT/results.json and the per-episode motion files (rollout and
    reference, `vaic info` / `vaic view OUT` read them); `table RESULTS...` prints the
    paper's table of one or more results (one row per method, best per column marked);
    `worker` runs jobs of a results service's database (`vaic serve`)."""

    action: Annotated[Literal["run", "table", "worker"], tyro.conf.Positional]
    """run, table or worker."""
    results: Annotated[tuple[Path, ...], tyro.conf.Positional] = ()
    """table: results.json files or the folders holding them."""
    policy: str = "track"
    """run: zero, random, track, stand, or an ONNX policy file (contract C2)."""
    motions: tuple[str, ...] = ()
    """run: motion files or folders of them."""
    episodes: int = 1
    """run: episodes per motion."""
    seed: int = 0
    """run: seed (results are the same for a seed, whatever --workers)."""
    out: Path = Path("out/eval")
    """run: output folder."""
    backend: Literal["cpu", "warp"] = "cpu"
    """run: simulation backend."""
    randomize: bool = False
    """run: domain randomization."""
    random_start: bool = False
    """run: start episodes at random reference frames (default: the clips' first frames)."""
    max_steps: int | None = None
    """run: policy steps per episode at most (default: the whole clip)."""
    workers: int = 1
    """run: motions evaluated in parallel processes."""
    suite: str | None = None
    """run: a named suite (box, cart, skateboard, box-carry, ablation) instead of one category."""
    category: str | None = None
    """run: the episodes' category (default: the object's name); table: the category shown
    (default: all)."""
    method: str | None = None
    """run: the method's name in tables (default: the policy)."""
    terrain: Literal["flat", "slope", "stairs"] = "flat"
    """run: terrain (a suite sets its own)."""
    object_folder: Path | None = None
    """run: the object's asset folder (default: built from the motion's mesh)."""
    object_mass_kg: float = 2.0
    """run: mass of an object built from a motion's mesh, kg."""
    format: Literal["md", "latex", "html"] = "md"
    """table: output format."""
    layout: Literal["auto", "metrics", "grid"] = "auto"
    """table: metrics (SR + ten metrics), grid (successes per category, the box-carry
    comparison) or auto (the suite's)."""
    output: Path | None = None
    """table: write the table to this file (atomically) instead of printing it."""
    db: str | None = None
    """worker: database URL (sqlite:///FILE or postgresql+psycopg://...)."""
    concurrency: int = 1
    """worker: jobs run at once (one process each)."""
    data_root: tuple[Path, ...] = ()
    """worker: folders the jobs' paths must resolve under (default: the current folder)."""
    executor: Literal["local", "ray"] = "local"
    """worker: run job batches in local processes or on a Ray cluster (extra [cluster])."""
    ray_address: str | None = None
    """worker: the Ray cluster's address (ray.init(address=...)); default: a local instance."""
    poll_s: float = 0.5
    """worker: seconds between claims when the queue is empty."""
    max_jobs: int | None = None
    """worker: stop after this many jobs (default: run until interrupted)."""
    exit_when_empty: bool = False
    """worker: stop when the queue is drained (nothing queued, nothing running)."""
    heartbeat_s: float = 2.0
    """worker: seconds between heartbeats of a running job."""
    stale_s: float = 30.0
    """worker: requeue running jobs without a heartbeat for this long, s."""
    no_progress: bool = False
    """run: hide the progress bar."""


def run_eval_command(cmd: EvalCommand) -> int:
    if cmd.action == "run":
        return _run(cmd)
    if cmd.action == "table":
        return _table(cmd)
    return _worker(cmd)


def _spec(cmd: EvalCommand):
    from eval.spec import EvalSpec

    if not cmd.motions:
        raise ConfigError("give --motions (motion files or folders; see vaic eval --help)")
    return EvalSpec(
        policy=cmd.policy,
        motions=tuple(cmd.motions),
        episodes=cmd.episodes,
        seed=cmd.seed,
        backend=cmd.backend,
        randomize=cmd.randomize,
        random_start=cmd.random_start,
        max_steps=cmd.max_steps,
        category=cmd.category,
        method=cmd.method,
        object_folder=None if cmd.object_folder is None else str(cmd.object_folder),
        object_mass_kg=cmd.object_mass_kg,
        terrain=cmd.terrain,
        workers=cmd.workers,
    )


def _run(cmd: EvalCommand) -> int:
    from rich.console import Console
    from rich.progress import Progress

    from eval.run import expand_motions, run_eval, run_suite
    from eval.table import grid_table, metrics_table

    spec = _spec(cmd)
    console = Console()
    n = len(expand_motions(spec.motions))
    with Progress(console=console, disable=cmd.no_progress, transient=True) as bar:
        task = bar.add_task(f"evaluating {spec.method_name}", total=None if cmd.suite else n)

        def progress(_i):
            bar.advance(task)

        if cmd.suite:
            doc = run_suite(spec, cmd.suite, cmd.out, progress, say=console.print)
        else:
            doc = run_eval(spec, cmd.out, progress)
    if doc["episodes"]:
        if doc.get("suite") and doc["suite"]["layout"] == "grid":
            print(grid_table([doc], doc["suite"]["categories"], "md"))
        else:
            cats = [c for c in doc["aggregates"] if c != "all"]
            for c in [*cats, "all"] if len(cats) > 1 else ["all"]:
                print(metrics_table([doc], "md", c, title=f"{doc['method']}: {c}"))
    else:
        console.print("no episodes were run (every case lacks its data, see above)")
    print(
        f"wrote {cmd.out}/results.json and {len(doc['episodes'])} episodes under {cmd.out}/episodes/"
    )
    return 0


def _table(cmd: EvalCommand) -> int:
    from eval.run import load_results
    from eval.table import grid_table, metrics_table
    from hoidata.atomic import atomic_path

    if not cmd.results:
        raise ConfigError("give at least one results.json (or its folder) to `vaic eval table`")
    docs = [load_results(p) for p in cmd.results]
    suite = next((d["suite"] for d in docs if d.get("suite")), None)
    layout = cmd.layout
    if layout == "auto":
        layout = suite["layout"] if suite else "metrics"
    if layout == "grid":
        cats = (
            suite["categories"]
            if suite
            else sorted({c for d in docs for c in d["aggregates"] if c != "all"})
        )
        text = grid_table(docs, cats, cmd.format)
    else:
        text = metrics_table(docs, cmd.format, cmd.category or "all")
    for d in docs:
        for m in d.get("missing", []):
            note = f"missing: {m['category']}: {m['reason']}"
            text += {"md": f"\n_{note}_\n", "latex": f"% {note}\n", "html": f"<p>{note}</p>\n"}[
                cmd.format
            ]
    if cmd.output is None:
        print(text, end="")
    else:
        with atomic_path(cmd.output, suffix=cmd.output.suffix or ".txt") as tmp:
            Path(tmp).write_text(text)
        print(f"wrote {cmd.output}")
    return 0


def _worker(cmd: EvalCommand) -> int:
    from eval.service.worker import WorkerConfig, run_worker

    if not cmd.db:
        raise ConfigError("give --db URL (sqlite:///FILE or postgresql+psycopg://...)")
    cfg = WorkerConfig(
        db=cmd.db,
        concurrency=cmd.concurrency,
        data_roots=tuple(str(p) for p in (cmd.data_root or (Path.cwd(),))),
        executor=cmd.executor,
        ray_address=cmd.ray_address,
        poll_s=cmd.poll_s,
        max_jobs=cmd.max_jobs,
        exit_when_empty=cmd.exit_when_empty,
        heartbeat_s=cmd.heartbeat_s,
        stale_s=cmd.stale_s,
    )
    return run_worker(cfg)
