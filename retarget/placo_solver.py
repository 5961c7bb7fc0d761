"""The placo method (`vaic retarget --solver placo`): the mink method's per-frame IK
(same tasks, targets, weights, posture pull, joint limits, warm start) solved by placo's
KinematicsSolver, in a separate process.

placo 0.10.2 pins pin==3.8.0, which needs numpy<2.4; the project pins pin==4.1.0 and
numpy==2.4.6, so placo cannot be installed beside vaic. It runs in an interpreter of its
own (`RetargetConfig.placo_python`, else the `VAIC_PLACO_PYTHON` variable, else this
interpreter, if it can import placo): `retarget/placo_worker.py` imports numpy and placo
only and exchanges plain .npz arrays with this process (docs/retargeting.md).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from hoidata.errors import ConfigError, VaicError
from hoidata.robot import RobotSource, resolve_robot_xml, robot_spec
from hoidata.rotations import quat_to_mat
from retarget.config import RetargetConfig
from retarget.targets import Targets

WORKER = Path(__file__).with_name("placo_worker.py")
#: Environment variable naming the Python interpreter that has placo.
PLACO_PYTHON_ENV = "VAIC_PLACO_PYTHON"
#: Weight of placo's regularization of each step (|dq|^2), in the role of the mink
#: method's per-task Levenberg-Marquardt damping (mink FrameTask lm_damping=1.0): with the
#: mink method's ik_damping (1e-3) alone placo's per-frame steps chatter (mean joint jerk
#: 2395 rad/s^3 on the shared clip; 299 with this).
PLACO_STEP_DAMPING = 1.0
#: Longest a clip's placo solve may take, seconds.
TIMEOUT_S = 3600.0

_SETUP = (
    "placo needs its own environment (placo 0.10.2 pins pin==3.8.0 and numpy<2.4, vaic pins "
    "pin==4.1.0 and numpy==2.4.6): python -m venv ~/.venvs/placo && ~/.venvs/placo/bin/pip "
    "install placo==0.10.2, then pass --config.placo-python ~/.venvs/placo/bin/python or set "
    f"{PLACO_PYTHON_ENV}"
)


def placo_python(cfg: RetargetConfig) -> str:
    """The interpreter that runs the worker."""
    return cfg.placo_python or os.environ.get(PLACO_PYTHON_ENV) or sys.executable


def robot_xml_for_placo(source: RobotSource, scene) -> str:
    """The robot's MJCF for placo's (pinocchio's) MJCF reader: the kinematic tree with the
    IK sites of `scene`, without the visual geoms and their meshes (placo would load every
    STL; the model's kinematics and inertias are unchanged)."""
    spec = robot_spec(source)
    spec.meshdir = str((resolve_robot_xml(source).parent / (spec.meshdir or "")).resolve())
    for geom in [g for g in spec.geoms if g.contype == 0 and g.conaffinity == 0]:
        spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)
    model = scene.model
    for s in range(model.nsite):
        name = model.site(s).name
        if spec.site(name) is None:
            body = spec.body(model.body(int(model.site_bodyid[s])).name)
            if body is not None:
                body.add_site(name=name, pos=model.site_pos[s].tolist())
    return spec.to_xml()


def build_problem(scene, targets: Targets, specs, cfg: RetargetConfig, q_init: np.ndarray, robot):
    """The worker's input: per task its frame and per-frame targets and weights, the same
    as the mink method's (placo's soft weights multiply squared errors, mink's costs the
    errors: placo weight = cost^2)."""
    t_count = len(targets.orientations["pelvis"])
    w = cfg.weights
    k_count = len(specs)
    pos = np.zeros((k_count, t_count, 3))
    pos_w = np.zeros((k_count, t_count))
    rot = np.tile(np.eye(3), (k_count, t_count, 1, 1))
    rot_w = np.zeros((k_count, t_count))
    for k, spec in enumerate(specs):
        if spec.target in targets.positions and spec.position_cost > 0:
            pos[k] = targets.positions[spec.target]
            base = np.full(t_count, spec.position_cost)
            if spec.target.endswith("_hand_b") and targets.object_pos_w is not None:
                beta = targets.hand_contact_weight[:, 0 if spec.target.startswith("left") else 1]
                base = beta * w.hands_contact + (1 - beta) * w.hands_free
            pos_w[k] = (base * targets.position_weights[spec.target]) ** 2
        if spec.target in targets.orientations and spec.orientation_cost > 0:
            rot[k] = quat_to_mat(targets.orientations[spec.target])
            rot_w[k] = spec.orientation_cost**2
    return {
        "robot_xml": np.array(robot_xml_for_placo(robot, scene)),
        "joint_names": np.array(scene.robot.joint_names),
        "task_names": np.array([s.target for s in specs]),
        "task_frames": np.array([s.frame for s in specs]),
        "position_targets": pos,
        "position_weights": pos_w,
        "orientation_targets": rot,
        "orientation_weights": rot_w,
        "iterations": np.array(cfg.ik_iterations),
        "first_iterations": np.array(cfg.ik_iterations * 8),
        "tolerance": np.array(cfg.ik_tolerance),
        "posture_weight": np.array(w.posture**2),
        "damping": np.array(cfg.ik_damping + PLACO_STEP_DAMPING),
        "qpos_init": np.asarray(q_init, dtype=np.float64),
    }


def solve_placo(problem: dict, cfg: RetargetConfig) -> tuple[np.ndarray, float]:
    """Run the worker on a problem: (T, nq) qpos and the worker's solve seconds."""
    python = placo_python(cfg)
    with tempfile.TemporaryDirectory(prefix="vaic-placo-") as tmp:
        src, dst = Path(tmp) / "problem.npz", Path(tmp) / "result.npz"
        np.savez(src, **problem)
        try:
            proc = subprocess.run(
                [python, str(WORKER), str(src), str(dst)],
                capture_output=True,
                text=True,
                timeout=TIMEOUT_S,
                check=False,
            )
        except FileNotFoundError:
            raise ConfigError(f"placo_python: no interpreter at '{python}'; {_SETUP}") from None
        except subprocess.TimeoutExpired:
            raise VaicError(f"the placo solve took longer than {TIMEOUT_S:.0f} s") from None
        if proc.returncode != 0:
            if "No module named 'placo'" in proc.stderr:
                raise ConfigError(f"'{python}' cannot import placo; {_SETUP}")
            tail = proc.stderr.strip().splitlines()[-3:]
            raise VaicError(f"the placo worker failed ({python}): {' | '.join(tail)}")
        with np.load(dst, allow_pickle=False) as f:
            qpos, seconds = f["qpos"].copy(), float(f["seconds"])
    if qpos.shape != (problem["position_targets"].shape[1], problem["qpos_init"].shape[0]):
        raise VaicError(f"the placo worker returned qpos of shape {qpos.shape}")
    qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
    return qpos, seconds


def check_placo_frames(scene, specs) -> None:
    """Every task frame must be a body or site of the robot."""
    model = scene.model
    for spec in specs:
        kind = mujoco.mjtObj.mjOBJ_SITE if spec.frame_type == "site" else mujoco.mjtObj.mjOBJ_BODY
        if mujoco.mj_name2id(model, kind, spec.frame) < 0:
            raise ConfigError(
                f"placo task '{spec.target}': the robot has no {spec.frame_type} '{spec.frame}'"
            )
