"""The results service on real databases (a SQLite file in WAL mode and a PostgreSQL server):
the jobs API, bad specs, tokens and origins, and the reliability of the queue: a worker
killed with SIGKILL mid-job, 100 concurrent submissions drained by 4 workers, the service
restarted mid-run, three failed attempts, atomic claims under contention.

PostgreSQL: VAIC_TEST_POSTGRES_URL (default postgresql+psycopg://postgres@127.0.0.1:5432/
postgres; .ci/run starts that server); each test gets a fresh database. Without a reachable
server those cases are skipped, saying so."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import pytest

from eval.service import queue as q
from eval.service.db import SCHEMA_HEAD, current_revision, make_engine, migrate
from vaic.cli import main

REPO = Path(__file__).resolve().parents[1]
PG_URL = os.environ.get(
    "VAIC_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
)


# -- real databases, real processes ---------------------------------------------------------


def _postgres_database():
    """(url, drop) of a fresh database on the test server; pytest.skip if none is reachable."""
    from sqlalchemy import create_engine
    from sqlalchemy.engine import make_url

    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 3})
    name = f"vaic_test_{uuid.uuid4().hex[:12]}"
    try:
        with admin.connect() as c:
            c.exec_driver_sql(f"CREATE DATABASE {name}")
    except Exception as exc:  # noqa: BLE001 - any connection failure: no server here
        pytest.skip(
            f"no PostgreSQL server reachable at {PG_URL} (set VAIC_TEST_POSTGRES_URL; .ci/run "
            f"starts one): {type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
        )
    url = make_url(PG_URL).set(database=name).render_as_string(hide_password=False)

    def drop():
        with admin.connect() as c:
            c.exec_driver_sql(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
        admin.dispose()

    return url, drop


@pytest.fixture(params=["sqlite", "postgresql"])
def db_url(request, tmp_path):
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'jobs.db'}"
        return
    url, drop = _postgres_database()
    yield url
    drop()


@pytest.fixture
def root(tmp_path):
    r = tmp_path / "data"
    r.mkdir()
    return r


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _vaic(args: list[str], log: Path) -> subprocess.Popen:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    fh = open(log, "ab")  # noqa: SIM115 - kept open for the process' lifetime
    return subprocess.Popen(
        [sys.executable, "-m", "vaic", *args], stdout=fh, stderr=subprocess.STDOUT, env=env
    )


class Service:
    """`vaic serve` on a database, as a process, restartable on the same port."""

    def __init__(self, db: str, root: Path, logs: Path):
        self.db, self.root, self.logs = db, root, logs
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None

    def start(self) -> Service:
        args = ["serve", "--db", self.db, "--port", str(self.port), "--data-root", str(self.root)]
        self.proc = _vaic(args, self.logs / "serve.log")
        deadline = time.time() + 90
        while time.time() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError((self.logs / "serve.log").read_text())
            try:
                if httpx.get(self.url + "/health", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError("vaic serve did not answer within 90 s")

    def stop(self, sig=signal.SIGTERM) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None


@pytest.fixture
def service(db_url, root, tmp_path):
    s = Service(db_url, root, tmp_path).start()
    yield s
    s.stop()


@pytest.fixture
def workers(db_url, root, tmp_path):
    """Start worker processes; all are killed at the end."""
    procs: list[subprocess.Popen] = []

    def start(*extra: str, name: str = "worker") -> subprocess.Popen:
        p = _vaic(
            [
                "eval",
                "worker",
                "--db",
                db_url,
                "--data-root",
                str(root),
                "--poll-s",
                "0.05",
                *extra,
            ],
            tmp_path / f"{name}-{len(procs)}.log",
        )
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


def _wait(predicate, timeout_s: float, what: str, every_s: float = 0.1):
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _job(service, job_id) -> dict:
    r = httpx.get(f"{service.url}/jobs/{job_id}", timeout=10)
    assert r.status_code == 200, r.text
    return r.json()


# -- the API ------------------------------------------------------------------------------


@pytest.mark.slow
def test_submit_status_list_cancel(service, root):
    r = httpx.post(f"{service.url}/jobs", json={"kind": "noop", "sleep_s": 0}, timeout=10)
    assert r.status_code == 201 and r.json()["status"] == "queued"
    a = r.json()["id"]
    motion = root / "m.npz"
    motion.write_bytes(b"")
    spec = {"kind": "eval", "policy": "track", "motions": ["m.npz"], "episodes": 2, "seed": 0}
    b = httpx.post(f"{service.url}/jobs", json=spec, timeout=10).json()["id"]
    job = _job(service, b)
    assert job["status"] == "queued" and job["attempts"] == 0 and job["max_attempts"] == 3
    assert job["kind"] == "eval" and job["spec"]["episodes"] == 2 and job["created_at"]
    assert job["result"] is None and job["error"] is None
    listed = httpx.get(f"{service.url}/jobs", params={"status": "queued"}, timeout=10).json()
    assert [j["id"] for j in listed["jobs"]] == [a, b]
    assert httpx.delete(f"{service.url}/jobs/{a}", timeout=10).json()["status"] == "canceled"
    assert _job(service, a)["status"] == "canceled"
    assert httpx.delete(f"{service.url}/jobs/{a}", timeout=10).status_code == 409
    assert httpx.delete(f"{service.url}/jobs/999999", timeout=10).status_code == 404
    assert httpx.get(f"{service.url}/jobs/999999", timeout=10).status_code == 404
    assert (
        httpx.get(f"{service.url}/jobs", params={"status": "bogus"}, timeout=10).status_code == 422
    )
    assert httpx.get(f"{service.url}/results", params={"policy": "track"}, timeout=10).json() == {
        "results": []
    }


@pytest.mark.slow
def test_bad_specs_are_clear_422s_and_queue_nothing(service, root, tmp_path):
    outside = tmp_path / "outside.npz"
    outside.write_bytes(b"")
    (root / "link.npz").symlink_to(outside)
    cases = [
        ({"kind": "eval", "policy": "track"}, "motions"),  # missing
        ({"kind": "eval", "motions": ["a.npz"], "episodes": "many"}, "episodes"),  # wrong type
        ({"kind": "eval", "motions": ["a.npz"], "episodes": 0}, "episodes"),  # out of range
        ({"kind": "eval", "motions": ["a.npz"], "backend": "tpu"}, "backend"),
        ({"kind": "eval", "motions": ["a.npz"], "colour": "red"}, "colour"),  # unknown field
        ({"kind": "bake", "motions": ["a.npz"]}, "kind"),  # unknown kind
        ({"motions": ["a.npz"]}, "kind"),
        ({"kind": "eval", "motions": ["/etc/passwd"]}, "motions"),  # outside the roots
        ({"kind": "eval", "motions": ["../outside.npz"]}, "motions"),
        ({"kind": "eval", "motions": ["link.npz"]}, "motions"),  # a symlink out of them
        ({"kind": "eval", "motions": ["a.npz"], "out": "/tmp/elsewhere"}, "out"),
        ({"kind": "eval", "motions": ["a.npz"], "policy": "/etc/p.onnx"}, "policy"),
        ({"kind": "retarget", "inputs": ["/root/clip.pt"]}, "inputs"),
    ]
    for body, field in cases:
        r = httpx.post(f"{service.url}/jobs", json=body, timeout=10)
        assert r.status_code == 422, (body, r.text)
        errors = r.json()["errors"]
        assert any(e["field"] == field for e in errors), (body, errors)
    for raw in (b"not json", b"[1, 2]"):
        r = httpx.post(
            f"{service.url}/jobs",
            content=raw,
            headers={"content-type": "application/json"},
            timeout=10,
        )
        assert r.status_code == 422 and r.json()["errors"][0]["field"] == "body"
    assert httpx.get(f"{service.url}/jobs", timeout=10).json()["jobs"] == []


def test_token_origin_and_bind_rules(tmp_path, root, capsys):
    from fastapi.testclient import TestClient

    from eval.service.app import ServiceConfig, create_app
    from hoidata.errors import ConfigError

    db = f"sqlite:///{tmp_path / 'auth.db'}"
    with pytest.raises(ConfigError, match="token-file"):
        create_app(ServiceConfig(db=db, host="0.0.0.0", data_roots=(str(root),)))
    assert main(["serve", "--db", db, "--host", "0.0.0.0", "--data-root", str(root)]) == 2
    assert "--token-file" in capsys.readouterr().err
    token = tmp_path / "token"
    token.write_text("s3cret-token-0123456789\n")
    app = create_app(
        ServiceConfig(
            db=db, host="0.0.0.0", port=8765, token_file=str(token), data_roots=(str(root),)
        )
    )
    c = TestClient(app, base_url="http://10.0.0.5:8765")
    assert c.get("/health").status_code == 401
    assert c.get("/health", headers={"authorization": "Bearer wrong"}).status_code == 401
    ok = {"authorization": "Bearer s3cret-token-0123456789"}
    assert c.get("/health", headers=ok).status_code == 200
    assert c.post("/jobs", json={"kind": "noop"}).status_code == 401
    assert c.post("/jobs", json={"kind": "noop"}, headers=ok).status_code == 201
    # on loopback: foreign origins and foreign Host headers (DNS rebinding) are refused
    local = TestClient(create_app(ServiceConfig(db=db, port=8765, data_roots=(str(root),))))
    assert local.get("/health", headers={"origin": "http://evil.example"}).status_code == 403
    assert local.get("/health", headers={"origin": "http://127.0.0.1:8765"}).status_code == 200
    assert local.get("/health", headers={"host": "evil.example"}).status_code == 403
    short = tmp_path / "short"
    short.write_text("abc")
    with pytest.raises(ConfigError, match="16 characters"):
        create_app(
            ServiceConfig(db=db, host="0.0.0.0", token_file=str(short), data_roots=(str(root),))
        )


def test_migrations_are_idempotent_and_keep_data(db_url):
    engine = make_engine(db_url)
    assert current_revision(engine) is None
    assert migrate(engine) == SCHEMA_HEAD
    job = q.submit(engine, "noop", {"kind": "noop"})
    assert migrate(engine) == SCHEMA_HEAD  # a second start: nothing changes
    assert q.get_job(engine, job).status == "queued"
    engine.dispose()


# -- the queue ----------------------------------------------------------------------------


def test_claims_are_atomic_under_contention(db_url):
    engine = make_engine(db_url)
    migrate(engine)
    ids = [q.submit(engine, "noop", {"kind": "noop"}) for _ in range(120)]
    claimed: list[int] = []
    lock = threading.Lock()

    def drain(k):
        eng = make_engine(db_url)
        while True:
            c = q.claim(eng, f"t{k}")
            if c is None:
                break
            with lock:
                claimed.append(c.id)
            assert q.complete(eng, c.id, c.token, {"by": k}, [])
            assert not q.complete(eng, c.id, c.token, {"by": k}, [])  # never twice
        eng.dispose()

    threads = [threading.Thread(target=drain, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == ids  # every job claimed exactly once
    assert q.count_jobs(engine, "done") == 120
    engine.dispose()


def test_stale_claims_are_requeued_and_lose_their_write(db_url):
    engine = make_engine(db_url)
    migrate(engine)
    job = q.submit(engine, "noop", {"kind": "noop"})
    old = q.claim(engine, "a")
    time.sleep(0.3)
    assert q.requeue_stale(engine, stale_after_s=0.2) == 1
    new = q.claim(engine, "b")
    assert new.id == job and new.attempts == 2
    row = {"policy": "p", "method": "m", "suite": None, "category": "all", "episodes": 1,
           "success_rate": 1.0, "metrics": {}, "out": None}  # fmt: skip
    assert not q.heartbeat(engine, job, old.token)
    assert not q.complete(engine, job, old.token, {"by": "a"}, [row])  # the old worker lost it
    assert q.complete(engine, job, new.token, {"by": "b"}, [row])
    assert q.get_job(engine, job).result == {"by": "b"}
    assert len(q.list_results(engine, policy="p")) == 1
    engine.dispose()


# -- workers as processes -----------------------------------------------------------------


@pytest.mark.slow
def test_a_job_failing_three_times_is_failed_with_its_error(service, workers):
    job = httpx.post(
        f"{service.url}/jobs", json={"kind": "noop", "fail": "boom 42"}, timeout=10
    ).json()["id"]
    w = workers("--exit-when-empty")
    assert w.wait(90) == 0
    j = _job(service, job)
    assert j["status"] == "failed" and j["attempts"] == 3 and "boom 42" in j["error"]
    assert j["result"] is None


@pytest.mark.slow
def test_100_concurrent_submissions_4_workers_each_done_once(service, workers):
    for _ in range(4):
        workers()
    with ThreadPoolExecutor(32) as pool:
        responses = list(
            pool.map(
                lambda i: httpx.post(
                    f"{service.url}/jobs", json={"kind": "noop", "sleep_s": 0.02}, timeout=60
                ),
                range(100),
            )
        )
    assert all(r.status_code == 201 for r in responses)
    ids = sorted(r.json()["id"] for r in responses)
    assert len(set(ids)) == 100

    def all_done():
        jobs = httpx.get(f"{service.url}/jobs", params={"limit": 1000}, timeout=30).json()["jobs"]
        return jobs if sum(j["status"] == "done" for j in jobs) == 100 else None

    jobs = _wait(all_done, 180, "100 jobs done")
    assert sorted(j["id"] for j in jobs) == ids  # none lost, none extra
    for j in jobs:
        assert j["attempts"] == 1 and j["result"]["job"] == j["id"] and j["error"] is None


@pytest.mark.slow
def test_worker_sigkilled_mid_job_is_requeued_and_completed_once(service, workers):
    job = httpx.post(f"{service.url}/jobs", json={"kind": "noop", "sleep_s": 3}, timeout=10).json()[
        "id"
    ]
    a = workers("--heartbeat-s", "0.2", "--stale-s", "1.5", name="a")
    first = _wait(lambda: (j := _job(service, job))["status"] == "running" and j, 60, "a claim")
    assert first["worker"].split(":")[1] == str(a.pid)
    a.send_signal(signal.SIGKILL)
    a.wait()
    b = workers("--heartbeat-s", "0.2", "--stale-s", "1.5", "--exit-when-empty", name="b")
    assert b.wait(120) == 0
    j = _job(service, job)
    assert j["status"] == "done" and j["attempts"] == 2
    assert j["result"]["pid"] != a.pid and j["result"]["job"] == job


@pytest.mark.slow
def test_service_restart_mid_run_keeps_queued_and_running_jobs(service, workers, db_url):
    ids = [
        httpx.post(f"{service.url}/jobs", json={"kind": "noop", "sleep_s": 1.5}, timeout=10).json()[
            "id"
        ]
        for _ in range(6)
    ]
    workers()
    _wait(lambda: _job(service, ids[0])["status"] == "running", 60, "the first claim")
    service.stop()
    engine = make_engine(db_url)
    during = {j.id: j.status for j in q.list_jobs(engine)}  # what the database holds now
    engine.dispose()
    assert sorted(during) == ids and "queued" in during.values()
    service.start()  # same database, same port; the worker went on meanwhile
    for j in ids:
        assert _job(service, j)["status"] in ("queued", "running", "done")
    for j in ids:
        _wait(lambda j=j: _job(service, j)["status"] == "done", 60, f"job {j} done")
        assert _job(service, j)["attempts"] == 1


# -- a real evaluation job ----------------------------------------------------------------


@pytest.mark.slow
def test_eval_job_survives_a_sigkilled_worker_and_stores_its_results_once(
    service, workers, root, omomo_retarget, monkeypatch, tmp_path
):
    monkeypatch.setenv("VAIC_CACHE", str(tmp_path / "cache"))
    omomo_retarget.motion.save(root / "sub3_largebox_003.npz")
    spec = {"kind": "eval", "policy": "track", "motions": ["sub3_largebox_003.npz"], "episodes": 2,
            "seed": 3, "max_steps": 12, "out": "evals/track"}  # fmt: skip
    job = httpx.post(f"{service.url}/jobs", json=spec, timeout=10).json()["id"]
    # worker a claims it and is killed while its job process runs
    a = workers("--heartbeat-s", "0.3", "--stale-s", "2", name="a")
    _wait(lambda: _job(service, job)["status"] == "running", 120, "worker a's claim")
    time.sleep(2.0)
    assert _job(service, job)["status"] == "running"
    a.send_signal(signal.SIGKILL)
    a.wait()
    b = workers("--heartbeat-s", "0.3", "--stale-s", "2", "--exit-when-empty", name="b")
    assert b.wait(300) == 0
    j = _job(service, job)
    assert j["status"] == "done", j["error"]
    assert j["attempts"] == 2 and j["worker"].split(":")[1] == str(b.pid)
    doc = json.loads((root / "evals" / "track" / "results.json").read_text())
    assert j["result"]["aggregates"] == doc["aggregates"] and len(doc["episodes"]) == 2
    stored = httpx.get(f"{service.url}/results", params={"policy": "track"}, timeout=10).json()[
        "results"
    ]
    # stored once: one row per category, all from this job
    assert sorted(r["category"] for r in stored) == ["all", "largebox"]
    agg = next(r for r in stored if r["category"] == "all")
    assert agg["job_id"] == job and agg["episodes"] == 2
    assert agg["metrics"]["E_rpe"] == doc["aggregates"]["all"]["metrics"]["E_rpe"]


@pytest.mark.slow
def test_ray_executor_runs_an_eval_job_on_a_local_ray_instance(
    tmp_path, root, omomo_retarget, monkeypatch
):
    ray = pytest.importorskip("ray", reason="the optional extra [cluster] (ray) is not installed")
    from eval.service.worker import Worker, WorkerConfig

    monkeypatch.setenv("VAIC_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("PYTHONPATH", str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    omomo_retarget.motion.save(root / "a.npz")
    omomo_retarget.motion.save(root / "b.npz")
    db = f"sqlite:///{tmp_path / 'ray.db'}"
    engine = make_engine(db)
    migrate(engine)
    spec = {"kind": "eval", "policy": "track", "motions": ["a.npz", "b.npz"], "episodes": 1,
            "max_steps": 8, "out": "ray-out"}  # fmt: skip
    from eval.service.jobs import JOB_SPEC

    job = q.submit(engine, "eval", JOB_SPEC.validate_python(spec).model_dump(mode="json"))
    try:
        w = Worker(
            WorkerConfig(db=db, executor="ray", exit_when_empty=True, data_roots=(str(root),))
        )
        assert w.run() == 0
        j = q.get_job(engine, job)
        assert j.status == "done", j.error
        doc = json.loads((root / "ray-out" / "results.json").read_text())
        assert sorted(r["clip"] for r in doc["episodes"]) == ["a", "b"]
        assert {r.category for r in q.list_results(engine)} == {"largebox", "all"}
    finally:
        ray.shutdown()
        engine.dispose()
