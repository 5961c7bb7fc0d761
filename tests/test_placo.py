"""`vaic retarget --solver placo`: the mink method's tasks solved by placo, run in placo's
own interpreter (placo 0.10.2 pins pin==3.8.0 and numpy<2.4; vaic pins pin 4.1.0 and
numpy 2.4.6). The end-to-end test needs that interpreter: VAIC_PLACO_PYTHON (see
docs/retargeting.md, "The placo method")."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hoidata.motion import RobotMotion
from retarget.quality import QualityReport
from tests.cli_run import run_vaic

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO.parent / "shared" / "data" / "omomo" / "sub3_largebox_003.pt"
PLACO_PYTHON = os.environ.get("VAIC_PLACO_PYTHON")


def retarget(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    return run_vaic("retarget", CLIP, "--out", tmp_path, "--no-progress", *extra)


def test_an_interpreter_without_placo_is_a_clear_error(tmp_path):
    proc = retarget(tmp_path, "--solver", "placo", "--config.placo-python", sys.executable)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    out = " ".join((proc.stdout + proc.stderr).split())
    assert "cannot import placo" in out and "pip install placo==0.10.2" in out
    assert "Traceback" not in out
    assert not (tmp_path / "sub3_largebox_003.npz").exists()


def test_an_unknown_solver_is_refused(tmp_path):
    proc = retarget(tmp_path, "--solver", "ceres")
    assert proc.returncode != 0
    assert "--solver: expected one of batch, mink, placo" in proc.stdout + proc.stderr


@pytest.mark.slow
@pytest.mark.skipif(
    not PLACO_PYTHON,
    reason="needs placo's interpreter: VAIC_PLACO_PYTHON (docs/retargeting.md, 'The placo method')",
)
def test_placo_retargets_the_shared_clip(tmp_path):
    proc = retarget(tmp_path, "--solver", "placo", "--config.placo-python", PLACO_PYTHON)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    motion = RobotMotion.load(tmp_path / "sub3_largebox_003.npz")
    assert motion.settings["retarget"]["method"] == "placo"
    assert motion.num_frames == 196 and np.isfinite(motion.qpos).all()
    np.testing.assert_allclose(np.linalg.norm(motion.qpos[:, 3:7], axis=1), 1.0, atol=1e-9)
    quality = json.loads((tmp_path / "sub3_largebox_003.quality.json").read_text())
    report = QualityReport.from_dict(
        {k: v for k, v in quality.items() if k in QualityReport.__dataclass_fields__}
    )
    # Computed the same way as for the other methods; what placo's per-frame IK (no
    # collision constraints) reaches on its own:
    assert report.joint_limit_violation_max_rad <= 1e-6
    assert report.ground_penetration_max_m <= 0.005  # the floor pass, as for every method
    assert report.contact_kept >= 0.98
    assert report.keypoint_error_mean_m < 0.06
    assert report.joint_jerk_mean_radps3 < 600
    assert report.stance_slip_mps < 0.03
    assert report.torque_limit_ratio_per_joint is not None
