"""Benchmark the results service's queue: no-op jobs/s with 1, 4 and 8 workers on SQLite
(WAL) and PostgreSQL, and the claim latency (p50 / p99).

    python bench/service.py [--jobs N] [--workers 1 4 8] [--db sqlite postgresql]
                            [--pg-url URL] [--json PATH]

Per database and worker count: a fresh database (a temporary SQLite file; a new database
on the PostgreSQL server at --pg-url, default $VAIC_TEST_POSTGRES_URL or
postgresql+psycopg://postgres@127.0.0.1:5432/postgres), migrated, filled with N `noop`
jobs; then W worker processes (each an `eval.service.worker.Worker` with concurrency 1, the
code `vaic eval worker` runs: requeue stale jobs, claim, heartbeat thread, complete) start
together and drain the queue until it is empty. jobs/s = N / (time from the start signal to
the last worker's exit); every claim that returned a job is timed inside the workers. The
baseline, measured in the same run, is 1 worker on SQLite. Process start-up (imports) is
outside the timed window. A database that is not reachable is reported, not faked.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
import uuid
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

DEFAULT_PG = os.environ.get(
    "VAIC_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)


def _worker_proc(db: str, ready, start, out) -> None:
    import eval.service.queue as q
    from eval.service.worker import Worker, WorkerConfig

    latencies: list[float] = []
    claim = q.claim

    def timed(engine, worker):
        t0 = time.perf_counter()
        c = claim(engine, worker)
        if c is not None:
            latencies.append(time.perf_counter() - t0)
        return c

    q.claim = timed
    w = Worker(WorkerConfig(db=db, exit_when_empty=True, poll_s=0.01))
    ready.release()
    start.wait()
    w.run()
    out.put(latencies)


def _fresh_db(kind: str, pg_url: str, tmp: Path):
    """(url, drop) or (None, reason)."""
    if kind == "sqlite":
        path = tmp / f"bench-{uuid.uuid4().hex[:8]}.db"
        return f"sqlite:///{path}", lambda: None
    from sqlalchemy import create_engine
    from sqlalchemy.engine import make_url

    admin = create_engine(pg_url, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3})
    name = f"vaic_bench_{uuid.uuid4().hex[:10]}"
    try:
        with admin.connect() as c:
            c.exec_driver_sql(f"CREATE DATABASE {name}")
    except Exception as exc:  # noqa: BLE001
        return None, f"no PostgreSQL server at {pg_url}: {type(exc).__name__}"

    def drop():
        with admin.connect() as c:
            c.exec_driver_sql(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
        admin.dispose()

    return make_url(pg_url).set(database=name).render_as_string(hide_password=False), drop


def run_one(db: str, jobs: int, workers: int) -> dict:
    from eval.service import queue as q
    from eval.service.db import make_engine, migrate

    engine = make_engine(db)
    migrate(engine)
    for _ in range(jobs):
        q.submit(engine, "noop", {"kind": "noop", "sleep_s": 0.0})
    ctx = mp.get_context("spawn")
    ready, start, out = ctx.Semaphore(0), ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_worker_proc, args=(db, ready, start, out)) for _ in range(workers)]
    for p in procs:
        p.start()
    for _ in procs:
        ready.acquire()
    t0 = time.perf_counter()
    start.set()
    lat: list[float] = []
    for _ in procs:
        lat += out.get()
    for p in procs:
        p.join()
    wall = time.perf_counter() - t0
    done = q.count_jobs(engine, "done")
    engine.dispose()
    lat.sort()

    def pct(p):
        return (
            1000 * lat[min(len(lat) - 1, int(round(p / 100 * (len(lat) - 1))))]
            if lat
            else float("nan")
        )

    return {"workers": workers, "jobs": jobs, "done": done, "wall_s": wall, "jobs_per_s": jobs / wall,
            "claims": len(lat), "claim_p50_ms": pct(50), "claim_p99_ms": pct(99)}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--jobs", type=int, default=300)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 4, 8])
    ap.add_argument(
        "--db", nargs="+", default=["sqlite", "postgresql"], choices=["sqlite", "postgresql"]
    )
    ap.add_argument("--pg-url", default=DEFAULT_PG)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    from rich.console import Console
    from rich.table import Table

    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        plan = [("sqlite", 1)] + [
            (d, w) for d in args.db for w in args.workers if (d, w) != ("sqlite", 1)
        ]
        for kind, w in plan:
            url, drop = _fresh_db(kind, args.pg_url, Path(tmp))
            if url is None:
                if drop not in notes:
                    notes.append(drop)
                continue
            try:
                r = run_one(url, args.jobs, w)
            finally:
                drop()
            r["db"] = kind
            rows.append(r)
            print(f"{kind} x{w}: {r['jobs_per_s']:.1f} jobs/s", file=sys.stderr)
    base = next(r for r in rows if r["db"] == "sqlite" and r["workers"] == 1)
    t = Table(
        title=f"results-service queue: {args.jobs} no-op jobs (baseline: SQLite, 1 worker, same run)"
    )
    for c in (
        "database",
        "workers",
        "done",
        "wall s",
        "jobs/s",
        "x baseline",
        "claim p50 ms",
        "claim p99 ms",
    ):
        t.add_column(c, justify="right")
    for r in sorted(rows, key=lambda r: (r["db"], r["workers"])):
        t.add_row(r["db"], str(r["workers"]), f"{r['done']}/{r['jobs']}", f"{r['wall_s']:.2f}",
                  f"{r['jobs_per_s']:.1f}", f"{r['jobs_per_s'] / base['jobs_per_s']:.2f}",
                  f"{r['claim_p50_ms']:.2f}", f"{r['claim_p99_ms']:.2f}")  # fmt: skip
    console = Console(width=120)
    console.print(t)
    for n in notes:
        console.print(f"skipped: {n}")
    console.print(f"CPU cores: {os.cpu_count()} (timings are noisy on a shared machine)")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "notes": notes}, indent=2))
    return 0 if all(r["done"] == r["jobs"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
