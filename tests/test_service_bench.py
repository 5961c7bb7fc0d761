"""bench/service.py runs end to end on a small queue (SQLite; PostgreSQL where reachable)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def test_bench_drains_every_job_and_reports_the_baseline(tmp_path, capsys):
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))
    import bench.service as bench

    out = tmp_path / "bench.json"
    assert bench.main(["--jobs", "12", "--workers", "1", "2", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    sqlite = [r for r in doc["rows"] if r["db"] == "sqlite"]
    assert [r["workers"] for r in sqlite] == [1, 2]
    for r in doc["rows"]:
        assert r["done"] == r["jobs"] == 12 and r["claims"] == 12 and r["jobs_per_s"] > 0
        assert r["claim_p50_ms"] <= r["claim_p99_ms"]
    pg = [r for r in doc["rows"] if r["db"] == "postgresql"]
    assert pg or any("PostgreSQL" in n for n in doc["notes"])
    assert "baseline: SQLite, 1 worker" in capsys.readouterr().out
