"""`vaic retarget --object-scale`: one motion per scale, the hands on the scaled box."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hoidata.motion import RobotMotion
from tests.cli_run import run_vaic

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"


def test_object_scale_writes_one_motion_per_scale(tmp_path):
    proc = run_vaic(
        "retarget", CLIP, "--out", tmp_path, "--object-scale", "0.5", "1.2", "--no-progress"
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    sizes = {}
    for k in (0.5, 1.2):
        motion = RobotMotion.load(tmp_path / f"sub3_largebox_003_scale{k:g}.npz")
        sizes[k] = np.ptp(motion.object_mesh_vertices, axis=0)
        quality = json.loads((tmp_path / f"sub3_largebox_003_scale{k:g}.quality.json").read_text())
        assert quality["contact_kept_left"] >= 0.98 and quality["contact_kept_right"] >= 0.98
        assert quality["hand_object_penetration_max_m"] <= 0.005
    np.testing.assert_allclose(sizes[1.2] / sizes[0.5], 1.2 / 0.5)
    assert not (tmp_path / "sub3_largebox_003.npz").exists()


def test_object_scale_out_of_range_is_a_clear_error(tmp_path):
    proc = run_vaic("retarget", CLIP, "--out", tmp_path, "--object-scale", "0")
    assert proc.returncode != 0
    assert "--object-scale" in proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
