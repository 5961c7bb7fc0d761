"""Frame-by-frame IK with placo: the worker that `retarget.placo_solver` runs.

    PYTHON retarget/placo_worker.py PROBLEM.npz RESULT.npz

It imports numpy and placo only (nothing of vaic): placo pins its own pinocchio (placo
0.10.2: pin==3.8.0, which needs numpy<2.4), which cannot share an environment with the
project's pins (pin==4.1.0, numpy==2.4.6), so it usually runs in an environment of its
own (docs/retargeting.md, "The placo method"). PROBLEM.npz holds plain arrays (no
pickles): the robot MJCF (text), the tasks and their per-frame targets and weights, the
settings and the first frame's qpos. RESULT.npz gets `qpos` (T, nq, MuJoCo order and
quaternion convention) and `seconds` (the solve's wall time).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _mat_to_quat_wxyz(mat: np.ndarray) -> np.ndarray:
    w = np.sqrt(max(0.0, 1.0 + mat[0, 0] + mat[1, 1] + mat[2, 2])) / 2.0
    x = np.copysign(
        np.sqrt(max(0.0, 1.0 + mat[0, 0] - mat[1, 1] - mat[2, 2])) / 2.0, mat[2, 1] - mat[1, 2]
    )
    y = np.copysign(
        np.sqrt(max(0.0, 1.0 - mat[0, 0] + mat[1, 1] - mat[2, 2])) / 2.0, mat[0, 2] - mat[2, 0]
    )
    z = np.copysign(
        np.sqrt(max(0.0, 1.0 - mat[0, 0] - mat[1, 1] + mat[2, 2])) / 2.0, mat[1, 0] - mat[0, 1]
    )
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def _quat_wxyz_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def solve(problem: dict) -> tuple[np.ndarray, float]:
    """(T, nq) qpos and the seconds the solve took, for one problem (see the module)."""
    import placo

    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "robot.xml"
        xml.write_text(str(problem["robot_xml"]))
        robot = placo.RobotWrapper(str(xml), placo.Flags.mjcf | placo.Flags.ignore_collisions)
    joint_names = [str(n) for n in problem["joint_names"]]
    frames = [str(n) for n in problem["task_frames"]]
    names = [str(n) for n in problem["task_names"]]
    pos_targets = problem["position_targets"]  # (K, T, 3)
    pos_weights = problem["position_weights"]  # (K, T); 0: no position task
    rot_targets = problem["orientation_targets"]  # (K, T, 3, 3)
    rot_weights = problem["orientation_weights"]  # (K, T)
    iterations = int(problem["iterations"])
    first_iterations = int(problem["first_iterations"])
    tolerance = float(problem["tolerance"])
    posture = float(problem["posture_weight"])
    q0 = np.asarray(problem["qpos_init"], dtype=np.float64)
    t_count = pos_targets.shape[1]

    solver = placo.KinematicsSolver(robot)
    solver.mask_fbase(False)
    solver.enable_joint_limits(True)
    solver.enable_velocity_limits(False)
    solver.add_regularization_task(float(problem["damping"]))
    position_tasks, orientation_tasks = {}, {}
    for k, frame in enumerate(frames):
        if pos_weights[k].any():
            position_tasks[k] = solver.add_position_task(frame, pos_targets[k, 0])
        if rot_weights[k].any():
            orientation_tasks[k] = solver.add_orientation_task(frame, rot_targets[k, 0])
    joints_task = solver.add_joints_task()

    def set_qpos(q: np.ndarray) -> None:
        pose = np.eye(4)
        pose[:3, :3] = _quat_wxyz_to_mat(q[3:7])
        pose[:3, 3] = q[:3]
        robot.set_T_world_fbase(pose)
        for j, name in enumerate(joint_names):
            robot.set_joint(name, float(q[7 + j]))
        robot.update_kinematics()

    def get_qpos() -> np.ndarray:
        pose = robot.get_T_world_fbase()
        joints = [robot.get_joint(n) for n in joint_names]
        return np.concatenate([pose[:3, 3], _mat_to_quat_wxyz(pose[:3, :3]), joints])

    out = np.empty((t_count, q0.shape[0]))
    set_qpos(q0)
    tick = time.perf_counter()
    q_prev = q0
    for t in range(t_count):
        for k, task in position_tasks.items():
            task.target_world = pos_targets[k, t]
            task.configure(f"{names[k]}_pos", "soft", float(max(pos_weights[k, t], 1e-9)))
        for k, task in orientation_tasks.items():
            task.R_world_frame = rot_targets[k, t]
            task.configure(f"{names[k]}_rot", "soft", float(max(rot_weights[k, t], 1e-9)))
        # The posture pull towards the previous frame's joint angles, as mink's PostureTask.
        joints_task.set_joints({n: float(q_prev[7 + j]) for j, n in enumerate(joint_names)})
        joints_task.configure("posture", "soft", posture)
        for _ in range(first_iterations if t == 0 else iterations):
            before = robot.state.q.copy()
            solver.solve(True)
            robot.update_kinematics()
            if np.linalg.norm(robot.state.q - before) < tolerance:
                break
        out[t] = get_qpos()
        q_prev = out[t]
    return out, time.perf_counter() - tick


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    with np.load(argv[1], allow_pickle=False) as f:
        problem = {k: f[k] for k in f.files}
    qpos, seconds = solve(problem)
    tmp = Path(argv[2]).with_name(Path(argv[2]).name + ".tmp.npz")
    np.savez(tmp, qpos=qpos, seconds=np.array(seconds))
    tmp.replace(argv[2])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
