"""The results service's HTTP API (FastAPI) on the jobs database.

POST /jobs (a job spec, eval.service.jobs) -> {"id"}; a bad spec or a path outside the data
roots is a 422 naming the field, and nothing is queued. GET /jobs/{id}, GET /jobs?status=,
DELETE /jobs/{id} (cancels a queued job), GET /results?policy=&suite=&method=&category=,
GET /health.

Safety: binds 127.0.0.1 by default; any other address requires a token (`token_file`),
checked on every request (`Authorization: Bearer TOKEN`). Requests from a foreign browser
origin (an `Origin` header other than the service's own) are refused, and so are Host
headers other than the bound address (DNS rebinding) while bound to loopback.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import hmac
import ipaddress
from pathlib import Path

from fastapi import FastAPI, HTTPException, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from eval.service import queue as q
from eval.service.db import JOB_STATUSES, make_engine, migrate
from eval.service.jobs import JOB_SPEC, OutsideDataRoots, check_paths
from hoidata.errors import ConfigError

API_VERSION = "1"


@dataclasses.dataclass(frozen=True)
class ServiceConfig:
    """The service."""

    db: str = "sqlite:///vaic-results.db"
    """Database URL."""
    host: str = "127.0.0.1"
    """Address to bind."""
    port: int = 8765
    """Port."""
    token_file: str | None = None
    """File holding the token every request must carry; required off loopback."""
    data_roots: tuple[str, ...] = (".",)
    """Folders the paths of job specs must resolve under."""


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_token(path: str | None) -> str | None:
    if path is None:
        return None
    p = Path(path)
    try:
        token = p.read_text().strip()
    except OSError as exc:
        raise ConfigError(f"{p}: --token-file: cannot read it ({exc.strerror or exc})") from None
    if len(token) < 16:
        raise ConfigError(f"{p}: --token-file: the token must have at least 16 characters")
    return token


def _iso(t: float | None) -> str | None:
    return None if t is None else dt.datetime.fromtimestamp(t, dt.UTC).isoformat()


def job_json(job) -> dict:
    return {
        "id": job.id,
        "kind": job.kind,
        "status": job.status,
        "attempts": job.attempts,
        "max_attempts": job.max_attempts,
        "created_at": _iso(job.created_s),
        "started_at": _iso(job.started_s),
        "finished_at": _iso(job.finished_s),
        "heartbeat_at": _iso(job.heartbeat_s),
        "worker": job.worker,
        "error": job.error,
        "spec": job.spec,
        "result": job.result,
    }


def _field_errors(exc: ValidationError) -> list[dict]:
    out = []
    for e in exc.errors():
        loc = [str(x) for x in e.get("loc", ()) if x not in ("body",)]
        # the discriminated union puts the kind first: ('eval', 'episodes') -> 'episodes'
        if loc and loc[0] in ("eval", "retarget", "noop"):
            loc = loc[1:]
        out.append({"field": ".".join(loc) or "kind", "message": e.get("msg", "invalid")})
    return out


def create_app(cfg: ServiceConfig, engine=None) -> FastAPI:
    """The API on `cfg.db` (migrated to the newest schema first)."""
    token = read_token(cfg.token_file)
    if not is_loopback(cfg.host) and token is None:
        raise ConfigError(
            f"--host {cfg.host} is not a loopback address: give --token-file (a token every "
            "request must carry)"
        )
    roots = tuple(str(Path(r).resolve()) for r in cfg.data_roots)
    for r in roots:
        if not Path(r).is_dir():
            raise ConfigError(f"{r}: --data-root: not a folder")
    engine = engine or make_engine(cfg.db)
    migrate(engine)
    app = FastAPI(title="vaic results service", version=API_VERSION, docs_url=None, redoc_url=None)
    app.state.engine = engine
    own_hosts = {cfg.host, "127.0.0.1", "localhost", "[::1]", "testserver"}

    @app.middleware("http")
    async def guard(request: Request, call_next):
        origin = request.headers.get("origin")
        if origin is not None:
            from urllib.parse import urlsplit

            o = urlsplit(origin)
            if o.hostname not in own_hosts or (o.port or 80) != cfg.port:
                return JSONResponse({"detail": f"foreign origin refused: {origin}"}, 403)
        if is_loopback(cfg.host):
            host = (request.headers.get("host") or "").rsplit(":", 1)[0]
            if host and host not in own_hosts:
                return JSONResponse({"detail": f"unknown Host header refused: {host}"}, 403)
        if token is not None:
            given = request.headers.get("authorization", "")
            if not hmac.compare_digest(given.encode(), f"Bearer {token}".encode()):
                return JSONResponse(
                    {"detail": "missing or wrong token (Authorization: Bearer TOKEN)"},
                    401,
                    headers={"WWW-Authenticate": "Bearer"},
                )
        return await call_next(request)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request, exc: RequestValidationError):
        return JSONResponse({"detail": "invalid request", "errors": exc.errors()}, 422)

    @app.get("/health")
    def health():
        return {"status": "ok", "api": API_VERSION, "queued": q.count_jobs(engine, "queued")}

    @app.post("/jobs", status_code=201)
    async def submit(request: Request):
        try:
            body = await request.json()
        except ValueError:
            return JSONResponse(
                {
                    "detail": "the body is not JSON",
                    "errors": [{"field": "body", "message": "expected a JSON object"}],
                },
                422,
            )
        if not isinstance(body, dict):
            return JSONResponse(
                {
                    "detail": "expected a JSON object",
                    "errors": [{"field": "body", "message": "expected a JSON object"}],
                },
                422,
            )
        if body.get("kind") not in ("eval", "retarget", "noop"):
            return JSONResponse(
                {
                    "detail": f"unknown job kind {body.get('kind')!r}: expected eval, retarget or noop",
                    "errors": [{"field": "kind", "message": "expected eval, retarget or noop"}],
                },
                422,
            )
        try:
            spec = JOB_SPEC.validate_python(body)
        except ValidationError as exc:
            errors = _field_errors(exc)
            fields = ", ".join(e["field"] for e in errors)
            return JSONResponse({"detail": f"invalid job spec: {fields}", "errors": errors}, 422)
        try:
            check_paths(spec, roots)
        except OutsideDataRoots as exc:
            return JSONResponse(
                {"detail": str(exc), "errors": [{"field": exc.field, "message": str(exc)}]}, 422
            )
        job_id = q.submit(engine, spec.kind, spec.model_dump(mode="json"))
        return {"id": job_id, "status": "queued"}

    @app.get("/jobs/{job_id}")
    def get_job(job_id: int):
        job = q.get_job(engine, job_id)
        if job is None:
            raise HTTPException(404, f"no job {job_id}")
        return job_json(job)

    @app.get("/jobs")
    def list_jobs(
        status: str | None = None,
        limit: int = Query(100, ge=1, le=1000),
        offset: int = Query(0, ge=0),
    ):
        if status is not None and status not in JOB_STATUSES:
            raise HTTPException(422, f"status must be one of {', '.join(JOB_STATUSES)}")
        return {"jobs": [job_json(j) for j in q.list_jobs(engine, status, limit, offset)]}

    @app.delete("/jobs/{job_id}")
    def cancel(job_id: int):
        changed, status = q.cancel(engine, job_id)
        if status is None:
            raise HTTPException(404, f"no job {job_id}")
        if not changed:
            raise HTTPException(409, f"job {job_id} is {status}: only queued jobs can be canceled")
        return {"id": job_id, "status": "canceled"}

    @app.get("/results")
    def results(
        policy: str | None = None,
        suite: str | None = None,
        method: str | None = None,
        category: str | None = None,
    ):
        rows = q.list_results(engine, policy=policy, suite=suite, method=method, category=category)
        return {
            "results": [
                {
                    "job_id": r.job_id,
                    "policy": r.policy,
                    "method": r.method,
                    "suite": r.suite,
                    "category": r.category,
                    "episodes": r.episodes,
                    "SR": r.success_rate,
                    "metrics": r.metrics,
                    "out": r.out,
                    "created_at": _iso(r.created_s),
                }
                for r in rows
            ]
        }

    return app


def serve(cfg: ServiceConfig) -> int:
    import uvicorn

    app = create_app(cfg)
    print(f"vaic results service on http://{cfg.host}:{cfg.port} (database {cfg.db})", flush=True)
    uvicorn.run(app, host=cfg.host, port=cfg.port, log_level="warning")
    return 0
