"""The jobs queue on the database: submit, atomic claims, heartbeats, requeue of stale jobs,
completion written once, failures with three attempts, cancellation.

Claims: PostgreSQL `UPDATE ... WHERE id = (SELECT ... FOR UPDATE SKIP LOCKED LIMIT 1)
RETURNING` (one statement, one round trip; concurrent claimers skip each other's rows);
SQLite a guarded `UPDATE ... WHERE id = (SELECT ...) AND status = 'queued' RETURNING` in a
`BEGIN IMMEDIATE` transaction (one writer at a time). A claim gives the job a fresh
`claim_token`; heartbeats, completion and failure only apply while the token is the job's
(a requeued job's old worker can no longer write), and the results table's unique
(job, category) key makes a second write of a result impossible.
"""

from __future__ import annotations

import dataclasses
import time
import uuid

from sqlalchemy import func, select, text, update
from sqlalchemy.engine import Engine
from sqlalchemy.orm import Session

from eval.service.db import Job, Result, is_sqlite

#: A running job whose heartbeat is older than this is requeued, s.
STALE_AFTER_S = 30.0
#: Attempts before a job is failed.
MAX_ATTEMPTS = 3


@dataclasses.dataclass(frozen=True)
class Claim:
    """A job claimed by a worker."""

    id: int
    kind: str
    spec: dict
    attempts: int
    token: str


def submit(engine: Engine, kind: str, spec: dict, max_attempts: int = MAX_ATTEMPTS) -> int:
    """Queue a job (spec already validated); returns its id."""
    with Session(engine) as s, s.begin():
        job = Job(
            kind=kind,
            spec=spec,
            status="queued",
            attempts=0,
            max_attempts=max_attempts,
            created_s=time.time(),
        )
        s.add(job)
        s.flush()
        return int(job.id)


def claim(engine: Engine, worker: str) -> Claim | None:
    """Atomically take the oldest queued job for `worker` (None if the queue is empty)."""
    token = uuid.uuid4().hex
    now = time.time()
    with engine.begin() as conn:
        if is_sqlite(engine):
            row = conn.execute(
                text(
                    "UPDATE jobs SET status='running', attempts=attempts+1, worker=:w, "
                    "claim_token=:t, started_s=:now, heartbeat_s=:now "
                    "WHERE id = (SELECT id FROM jobs WHERE status='queued' ORDER BY id LIMIT 1) "
                    "AND status='queued' RETURNING id, kind, spec, attempts"
                ),
                {"w": worker, "t": token, "now": now},
            ).first()
        else:
            # one round trip: the row lock of the subquery's SKIP LOCKED pick is the claim
            row = conn.execute(
                text(
                    "UPDATE jobs SET status='running', attempts=attempts+1, worker=:w, "
                    "claim_token=:t, started_s=:now, heartbeat_s=:now WHERE id = ("
                    "SELECT id FROM jobs WHERE status='queued' ORDER BY id "
                    "FOR UPDATE SKIP LOCKED LIMIT 1) RETURNING id, kind, spec, attempts"
                ),
                {"w": worker, "t": token, "now": now},
            ).first()
    if row is None:
        return None
    spec = row[2]
    if isinstance(spec, str):  # SQLite returns JSON columns of raw SQL as text
        import json

        spec = json.loads(spec)
    return Claim(id=int(row[0]), kind=str(row[1]), spec=spec, attempts=int(row[3]), token=token)


def heartbeat(engine: Engine, job_id: int, token: str) -> bool:
    """Refresh the job's heartbeat; False if the job is no longer this claim's (requeued,
    canceled or finished by another)."""
    with engine.begin() as conn:
        n = conn.execute(
            update(Job)
            .where(Job.id == job_id, Job.claim_token == token, Job.status == "running")
            .values(heartbeat_s=time.time())
        ).rowcount
    return n == 1


def complete(engine: Engine, job_id: int, token: str, result: dict, results: list[dict]) -> bool:
    """Mark the job done with `result` and store its aggregates `results`, in one
    transaction; False (nothing written) if the claim is no longer the job's."""
    now = time.time()
    with Session(engine) as s, s.begin():
        n = s.execute(
            update(Job)
            .where(Job.id == job_id, Job.claim_token == token, Job.status == "running")
            .values(status="done", result=result, finished_s=now, error=None, heartbeat_s=now)
        ).rowcount
        if n != 1:
            return False
        for r in results:
            s.add(Result(job_id=job_id, created_s=now, **r))
    return True


def fail(engine: Engine, job_id: int, token: str, error: str) -> str | None:
    """Record a failed attempt: the job is requeued, or `failed` with `error` after its
    last attempt. Returns the new status (None if the claim is no longer the job's)."""
    with engine.begin() as conn:
        row = conn.execute(
            update(Job)
            .where(Job.id == job_id, Job.claim_token == token, Job.status == "running")
            .values(
                status=_after_failure(),
                error=error[:10000],
                worker=None,
                claim_token=None,
                finished_s=time.time(),
            )
            .returning(Job.status)
        ).first()
    return None if row is None else str(row[0])


def _after_failure():
    from sqlalchemy import case

    return case((Job.attempts >= Job.max_attempts, "failed"), else_="queued")


def requeue_stale(engine: Engine, stale_after_s: float = STALE_AFTER_S) -> int:
    """Requeue running jobs whose heartbeat is older than `stale_after_s` (their worker
    stopped); a job out of attempts is `failed`. Returns how many."""
    cutoff = time.time() - stale_after_s
    with engine.begin() as conn:
        n = conn.execute(
            update(Job)
            .where(Job.status == "running", Job.heartbeat_s < cutoff)
            .values(
                status=_after_failure(),
                error=f"its worker stopped heartbeating for {stale_after_s:g} s",
                worker=None,
                claim_token=None,
            )
        ).rowcount
    return int(n or 0)


def cancel(engine: Engine, job_id: int) -> tuple[bool, str | None]:
    """Cancel a queued job: (True, 'canceled'); (False, its status) if it is not queued;
    (False, None) if there is no such job."""
    with engine.begin() as conn:
        n = conn.execute(
            update(Job)
            .where(Job.id == job_id, Job.status == "queued")
            .values(status="canceled", finished_s=time.time())
        ).rowcount
        if n == 1:
            return True, "canceled"
        row = conn.execute(select(Job.status).where(Job.id == job_id)).first()
    return False, None if row is None else str(row[0])


def get_job(engine: Engine, job_id: int) -> Job | None:
    with Session(engine) as s:
        job = s.get(Job, job_id)
        if job is not None:
            s.expunge(job)
        return job


def list_jobs(
    engine: Engine, status: str | None = None, limit: int = 100, offset: int = 0
) -> list[Job]:
    with Session(engine) as s:
        q = select(Job).order_by(Job.id).limit(limit).offset(offset)
        if status is not None:
            q = q.where(Job.status == status)
        jobs = list(s.scalars(q))
        for j in jobs:
            s.expunge(j)
        return jobs


def count_jobs(engine: Engine, status: str | None = None) -> int:
    with Session(engine) as s:
        q = select(func.count(Job.id))
        if status is not None:
            q = q.where(Job.status == status)
        return int(s.scalar(q) or 0)


def list_results(engine: Engine, **filters) -> list[Result]:
    with Session(engine) as s:
        q = select(Result).order_by(Result.id)
        for key, value in filters.items():
            if value is not None:
                q = q.where(getattr(Result, key) == value)
        rows = list(s.scalars(q))
        for r in rows:
            s.expunge(r)
        return rows
