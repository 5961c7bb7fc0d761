"""Start-up time of the `vaic` command against a bare interpreter, in the same run.

    python bench/cli.py [--repeat 5] [--json PATH]

Each row is a fresh `python` process (wall time from spawn to exit, best and median of
`--repeat`, runs of all rows interleaved so that the shared machine's load hits them alike):

- `python -c pass`: the interpreter alone (the floor);
- `import every command module`: what each call paid when the registry imported all
  subcommand modules eagerly (torch, scipy.signal, MuJoCo, viser...): the old cost;
- `vaic --help`, `vaic info MOTION.npz --json`: the lazy registry (only the named command's
  module is imported);
- `vaic retarget --help`: a command whose options need its config (MuJoCo, the solver's
  configuration) imported.

Wall time moves with the machine's load (printed in the title); the CPU time (user +
system of the child) much less.
"""

from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    sys.path.insert(0, str(_HERE))
    import _env  # noqa: E402

    _env.setup(one_core=False)

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

REPO = _HERE.parent
EAGER = (
    "import vaic.cli, vaic.commands_cli, vaic.objects_cli, vaic.sim_cli, vaic.view_cli, "
    "retarget.config, commands.stream, sim.rollout, web.app"
)


def _motion(folder: Path) -> Path:
    """A small real motion file (the G1 in its home pose, 10 frames)."""
    import mujoco
    import numpy as np

    from hoidata.motion import RobotMotion
    from hoidata.robot import RobotSource, load_robot

    model, info = load_robot(RobotSource())
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    t = 10
    return RobotMotion(
        fps=30.0,
        qpos=np.tile(model.qpos0, (t, 1)),
        joint_names=info.joint_names,
        body_names=info.body_names,
        body_pos_w=np.tile(data.xpos[1:], (t, 1, 1)),
        body_quat_w=np.tile(data.xquat[1:], (t, 1, 1)),
        robot=RobotSource().identifier,
    ).save(folder / "home.npz")


def _time(argv: list[str]) -> tuple[float, float]:
    """(wall s, CPU s of the child: user + system)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, cwd=REPO, env=env, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        motion = _motion(Path(tmp))
        rows = {
            "python -c pass (baseline)": [py, "-c", "pass"],
            "import every command module (old eager registry)": [py, "-c", EAGER],
            "vaic --help": [py, "-m", "vaic", "--help"],
            "vaic info MOTION.npz --json": [py, "-m", "vaic", "info", str(motion), "--json"],
            "vaic retarget --help": [py, "-m", "vaic", "retarget", "--help"],
        }
        for argv in rows.values():  # warm the file cache
            _time(argv)
        times: dict[str, list[tuple[float, float]]] = {k: [] for k in rows}
        for _ in range(args.repeat):
            for name, argv in rows.items():
                times[name].append(_time(argv))
    from rich.console import Console
    from rich.table import Table

    base = min(w for w, _ in times["python -c pass (baseline)"])
    load = os.getloadavg()[0]
    table = Table(
        title=f"vaic start-up, {args.repeat} runs each ({os.cpu_count()} CPUs, load {load:.1f})"
    )
    for col in ("what", "wall best s", "wall median s", "CPU best s", "wall best - baseline s"):
        table.add_column(col, justify="left" if col == "what" else "right")
    for name, ts in times.items():
        walls, cpus = [w for w, _ in ts], [c for _, c in ts]
        table.add_row(
            name,
            f"{min(walls):.3f}",
            f"{statistics.median(walls):.3f}",
            f"{min(cpus):.3f}",
            f"{min(walls) - base:.3f}",
        )
    Console(width=max(Console().width, 110)).print(table)
    if args.json:
        args.json.write_text(json.dumps(times, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
