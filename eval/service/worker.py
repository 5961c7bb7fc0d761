"""`vaic eval worker`: drain the jobs queue of a results database.

Each of `concurrency` slots loops: requeue stale jobs (their worker stopped heartbeating),
claim one job atomically (eval.service.queue.claim), run it while a thread heartbeats
every `heartbeat_s`, then write its result in one transaction (or record the failed
attempt: requeued, `failed` after the third). Evaluation and retargeting jobs run in a child
process (a crash or a leak of the job never takes the worker down; the child dies with
the worker: PR_SET_PDEATHSIG) or, with `executor="ray"`, as a Ray task on a cluster.
"""

from __future__ import annotations

import ctypes
import dataclasses
import multiprocessing as mp
import os
import signal
import socket
import sys
import threading
import time
import traceback

from eval.service import queue as q
from eval.service.db import make_engine, migrate
from hoidata.errors import ConfigError, VaicError


@dataclasses.dataclass(frozen=True)
class WorkerConfig:
    """A worker process."""

    db: str
    """Database URL."""
    concurrency: int = 1
    """Jobs run at once."""
    data_roots: tuple[str, ...] = (".",)
    """Folders every path of a job must resolve under."""
    executor: str = "local"
    """local (child processes) or ray (tasks on a Ray cluster)."""
    ray_address: str | None = None
    """Address of the Ray cluster (None: start a local instance)."""
    poll_s: float = 0.5
    """Seconds between claims while the queue is empty."""
    heartbeat_s: float = 2.0
    """Seconds between heartbeats of a running job."""
    stale_s: float = q.STALE_AFTER_S
    """A running job without a heartbeat for this long is requeued, s."""
    max_jobs: int | None = None
    """Stop after this many jobs (all slots together); None: run until stopped."""
    exit_when_empty: bool = False
    """Stop when the queue is drained: a claim finds nothing queued and no job is running
    (a running job may still stop heartbeating and be requeued)."""

    def __post_init__(self) -> None:
        if self.concurrency < 1:
            raise ConfigError(f"--concurrency must be >= 1, got {self.concurrency}")
        if self.executor not in ("local", "ray"):
            raise ConfigError(f"--executor must be local or ray, got {self.executor!r}")
        if not self.heartbeat_s > 0 or not self.stale_s > self.heartbeat_s:
            raise ConfigError("need 0 < heartbeat_s < stale_s")


def _die_with_parent() -> None:
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def _child(conn, kind, spec, roots, job_id) -> None:
    _die_with_parent()
    from eval.service.jobs import execute

    try:
        conn.send(("ok", execute(kind, spec, roots, job_id)))
    except BaseException as exc:  # noqa: BLE001 - every failure is reported to the parent
        conn.send(("error", _describe(exc)))
    finally:
        conn.close()


def _describe(exc: BaseException) -> str:
    if isinstance(exc, VaicError):
        return f"{type(exc).__name__}: {exc}"
    return "".join(traceback.format_exception_only(type(exc), exc)).strip()


class _Heartbeat(threading.Thread):
    def __init__(self, engine, claim: q.Claim, every_s: float):
        super().__init__(daemon=True)
        self.engine, self.claim, self.every_s = engine, claim, every_s
        self.stop = threading.Event()
        self.lost = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(self.every_s):
            try:
                if not q.heartbeat(self.engine, self.claim.id, self.claim.token):
                    self.lost.set()
                    return
            except Exception:  # noqa: BLE001 - a database hiccup: try again next beat
                continue


class Worker:
    def __init__(self, cfg: WorkerConfig):
        self.cfg = cfg
        self.engine = make_engine(cfg.db)
        migrate(self.engine)
        self.name = f"{socket.gethostname()}:{os.getpid()}"
        self.done = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._next_requeue = 0.0
        self._ray = None
        if cfg.executor == "ray":
            from eval.service.ray_executor import init_ray

            self._ray = init_ray(cfg.ray_address)

    def _take_slot(self) -> bool:
        with self._lock:
            if self.cfg.max_jobs is not None and self.done >= self.cfg.max_jobs:
                return False
            self.done += 1
            return True

    def _run_job(self, claim: q.Claim):
        """('ok', (result, rows)) or ('error', message), or ('lost', None) when the claim
        was taken away meanwhile (requeued or canceled)."""
        hb = _Heartbeat(self.engine, claim, self.cfg.heartbeat_s)
        hb.start()
        try:
            outcome = self._execute(claim, hb)
        finally:
            hb.stop.set()
            hb.join()
        return ("lost", None) if hb.lost.is_set() else outcome

    def _execute(self, claim: q.Claim, hb: _Heartbeat):
        if claim.kind == "noop":
            from eval.service.jobs import execute

            try:
                return "ok", execute(claim.kind, claim.spec, self.cfg.data_roots, claim.id)
            except Exception as exc:  # noqa: BLE001 - the job's failure is its error
                return "error", _describe(exc)
        if self._ray is not None:
            return self._run_ray(claim, hb)
        return self._run_child(claim, hb)

    def _run_child(self, claim: q.Claim, hb: _Heartbeat):
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(
            target=_child, args=(child, claim.kind, claim.spec, self.cfg.data_roots, claim.id)
        )
        proc.start()
        child.close()
        try:
            while True:
                if parent.poll(0.2):
                    try:
                        return parent.recv()
                    except EOFError:
                        break
                if not proc.is_alive():
                    if parent.poll(0):
                        continue
                    break
                if hb.lost.is_set() or self._stop.is_set():
                    proc.kill()
                    return "lost", None
        finally:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
            parent.close()
        return "error", f"the job's process ended with exit code {proc.exitcode}"

    def _run_ray(self, claim: q.Claim, hb: _Heartbeat):
        """The job's batch (its motions, its clips) as Ray tasks, driven from a thread of
        this worker; a lost claim stops waiting (the tasks finish, nothing is written)."""
        from eval.service.jobs import execute
        from eval.service.ray_executor import ray_map

        box: dict = {}

        def drive():
            try:
                box["out"] = (
                    "ok",
                    execute(claim.kind, claim.spec, self.cfg.data_roots, claim.id, ray_map),
                )
            except BaseException as exc:  # noqa: BLE001 - reported as the job's error
                box["out"] = ("error", _describe(getattr(exc, "cause", None) or exc))

        t = threading.Thread(target=drive, daemon=True)
        t.start()
        while t.is_alive():
            t.join(0.2)
            if hb.lost.is_set() or self._stop.is_set():
                return "lost", None
        return box["out"]

    def _maybe_requeue(self) -> None:
        """Requeue stale jobs, at most every stale_s / 4 per worker (not before each claim:
        that write would serialize the claims)."""
        now = time.monotonic()
        with self._lock:
            if now < self._next_requeue:
                return
            self._next_requeue = now + self.cfg.stale_s / 4
        q.requeue_stale(self.engine, self.cfg.stale_s)

    def _log(self, msg: str) -> None:
        print(f"vaic eval worker {self.name}: {msg}", file=sys.stderr, flush=True)

    def _retry(self, what: str, fn, *args):
        """fn(*args), retried through database outages (5 tries, backing off)."""
        for k in range(5):
            try:
                return fn(*args)
            except Exception as exc:  # noqa: BLE001 - a lost connection, a restart
                if k == 4:
                    raise
                self._log(f"{what}: {type(exc).__name__}: {exc}; retrying")
                self._stop.wait(min(10.0, 0.5 * 2**k))
        return None

    def slot(self) -> None:
        while not self._stop.is_set():
            try:
                self._retry("requeue", self._maybe_requeue)
            except Exception:  # noqa: BLE001 - the database is away: try again later
                self._stop.wait(self.cfg.poll_s * 20)
                continue
            if not self._take_slot():
                return
            try:
                claim = self._retry(
                    "claim", q.claim, self.engine, f"{self.name}:{threading.get_ident()}"
                )
            except Exception:  # noqa: BLE001
                claim = None
            if claim is None:
                with self._lock:
                    self.done -= 1
                if self.cfg.exit_when_empty and not self._retry(
                    "count", q.count_jobs, self.engine, "running"
                ):
                    return
                self._stop.wait(self.cfg.poll_s)
                continue
            self._log(f"job {claim.id} ({claim.kind}), attempt {claim.attempts}")
            t0 = time.monotonic()
            status, payload = self._run_job(claim)
            try:
                if status == "ok":
                    result, rows = payload
                    written = self._retry(
                        "complete", q.complete, self.engine, claim.id, claim.token, result, rows
                    )
                    self._log(f"job {claim.id} done in {time.monotonic() - t0:.1f} s" if written
                              else f"job {claim.id} finished but was no longer this worker's")  # fmt: skip
                elif status == "error":
                    new = self._retry("fail", q.fail, self.engine, claim.id, claim.token, payload)
                    self._log(f"job {claim.id} attempt {claim.attempts} failed ({new}): {payload}")
                else:
                    self._log(f"job {claim.id} was requeued or canceled meanwhile")
            except Exception as exc:  # noqa: BLE001 - the job becomes stale and is requeued
                self._log(f"job {claim.id}: cannot record its outcome: {exc}")

    def run(self) -> int:
        threads = [
            threading.Thread(target=self.slot, daemon=True) for _ in range(self.cfg.concurrency)
        ]
        for t in threads:
            t.start()
        try:
            while any(t.is_alive() for t in threads):
                for t in threads:
                    t.join(timeout=0.2)
        except KeyboardInterrupt:
            self._stop.set()
            for t in threads:
                t.join(timeout=10)
        return 0


def run_worker(cfg: WorkerConfig) -> int:
    return Worker(cfg).run()
