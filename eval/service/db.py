"""The database: SQLAlchemy 2.x tables, engines (SQLite in WAL mode, PostgreSQL through
psycopg 3) and Alembic migrations (eval/service/migrations).

Times are UNIX seconds (float) from the writer's clock; workers and the service are
expected to share NTP time (the stale-heartbeat timeout, 30 s by default, dwarfs the skew).
"""

from __future__ import annotations

import contextlib
import fcntl
from pathlib import Path

from sqlalchemy import (
    JSON,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    UniqueConstraint,
    create_engine,
    event,
    inspect,
)
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from hoidata.errors import ConfigError

#: The schema revision this code needs (the newest migration).
SCHEMA_HEAD = "0001"
JOB_STATUSES = ("queued", "running", "done", "failed", "canceled")


class Base(DeclarativeBase):
    pass


class Job(Base):
    """One job: a validated spec, its state and, once done, its result."""

    __tablename__ = "jobs"
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    kind: Mapped[str] = mapped_column(String(32))
    spec: Mapped[dict] = mapped_column(JSON)
    status: Mapped[str] = mapped_column(String(16), index=True, default="queued")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    max_attempts: Mapped[int] = mapped_column(Integer, default=3)
    created_s: Mapped[float] = mapped_column(Float)
    started_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    finished_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    heartbeat_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    worker: Mapped[str | None] = mapped_column(String(128), nullable=True)
    claim_token: Mapped[str | None] = mapped_column(String(64), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    result: Mapped[dict | None] = mapped_column(JSON, nullable=True)


class Result(Base):
    """A stored aggregate: one row per (job, category) of a done evaluation job."""

    __tablename__ = "results"
    __table_args__ = (UniqueConstraint("job_id", "category", name="uq_results_job_category"),)
    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id"), index=True)
    policy: Mapped[str] = mapped_column(String(512), index=True)
    method: Mapped[str] = mapped_column(String(256))
    suite: Mapped[str | None] = mapped_column(String(64), index=True, nullable=True)
    category: Mapped[str] = mapped_column(String(128))
    episodes: Mapped[int] = mapped_column(Integer)
    success_rate: Mapped[float | None] = mapped_column(Float, nullable=True)
    metrics: Mapped[dict] = mapped_column(JSON)
    out: Mapped[str | None] = mapped_column(Text, nullable=True)
    created_s: Mapped[float] = mapped_column(Float)


def is_sqlite(engine_or_url) -> bool:
    url = engine_or_url.url if isinstance(engine_or_url, Engine) else make_url(engine_or_url)
    return url.get_backend_name() == "sqlite"


def parse_db_url(url: str):
    """`url` as SQLAlchemy's URL; a string that is not one is a ConfigError naming it."""
    try:
        return make_url(url)
    except ArgumentError:
        raise ConfigError(
            f"--db {url!r}: not a database URL (sqlite:///FILE or postgresql+psycopg://...)"
        ) from None


def make_engine(url: str) -> Engine:
    """An engine for `url`: sqlite:///FILE (WAL journal, 30 s busy timeout, foreign keys)
    or postgresql+psycopg://... (pre-pinged pool). A bad URL is a ConfigError naming it."""
    parsed = parse_db_url(url)
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        if not parsed.database or parsed.database == ":memory:":
            raise ConfigError(f"--db {url!r}: give a file (sqlite:///FILE); workers share it")
        Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(parsed, connect_args={"timeout": 30.0})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn, _record):
            # let SQLAlchemy issue BEGIN itself (BEGIN IMMEDIATE for writers, see queue)
            dbapi_conn.isolation_level = None
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        @event.listens_for(engine, "begin")
        def _begin(conn):
            conn.exec_driver_sql("BEGIN IMMEDIATE")

        return engine
    if backend == "postgresql":
        if parsed.drivername == "postgresql":
            parsed = parsed.set(drivername="postgresql+psycopg")
        return create_engine(parsed, pool_pre_ping=True, pool_size=5, max_overflow=10)
    raise ConfigError(f"--db {url!r}: only sqlite and postgresql databases are supported")


def _alembic_config(engine: Engine):
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(Path(__file__).parent / "migrations"))
    cfg.attributes["engine"] = engine
    return cfg


@contextlib.contextmanager
def _migration_lock(engine: Engine):
    """One migrating process at a time: a file lock beside a SQLite file, an advisory
    lock on PostgreSQL."""
    if is_sqlite(engine):
        lock = Path(engine.url.database + ".migrate.lock")
        with open(lock, "a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)
    else:
        with engine.connect() as conn:
            conn.exec_driver_sql("SELECT pg_advisory_lock(727274)")
            try:
                yield
            finally:
                conn.exec_driver_sql("SELECT pg_advisory_unlock(727274)")
                conn.commit()


def migrate(engine: Engine) -> str:
    """Bring the schema to the newest revision (Alembic upgrade head); returns it."""
    from alembic import command
    from sqlalchemy.exc import DBAPIError

    try:
        with _migration_lock(engine):
            command.upgrade(_alembic_config(engine), "head")
        return current_revision(engine) or ""
    except DBAPIError as exc:
        first = str(exc.orig or exc).strip().splitlines()[0][:300]
        url = engine.url.render_as_string(hide_password=True)
        raise ConfigError(f"--db {url}: cannot use the database: {first}") from None


def current_revision(engine: Engine) -> str | None:
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        if not inspect(conn).has_table("alembic_version"):
            return None
        return MigrationContext.configure(conn).get_current_revision()
