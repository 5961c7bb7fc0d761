"""Benchmark the MuJoCo Warp backend against a bare `mujoco_warp.step` loop of the same scene.

    python bench/sim_warp.py                                  # a GPU: 1024 and 4096 envs
    python bench/sim_warp.py --device cpu --envs 4 --steps 50 # Warp's CPU device, tiny

Needs the `gpu` extra (`pip install -e '.[gpu]'`). For each number of envs N: a
`WarpBackend` steps fixed pseudo-random residual actions (normal, sd 0.05 rad, made on the
device beforehand) in episodes of 25 policy steps, all envs reset to qpos0 between episodes
(resets not timed); once with the default finite check on the targets (one device-to-host
sync per step) and once with `check_finite=False`. The bare loop is the limit: a second
`mujoco_warp.Data` of N worlds, per policy step one device copy of the joint targets our
backend used (recorded in the warm-up run) into `ctrl` and the 4 substeps of `mjw.step`
(one CUDA graph launch on a GPU, as in the backend), same episodes and resets. Timing:
`time.perf_counter` around each episode with the device synchronized at both ends; the best
of `--repeat` runs, as environment (policy) steps per second. The first backend's
construction time includes compiling the kernels (Warp caches them in ~/.cache/warp).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if __name__ == "__main__":
    # run as a script, sys.path[0] is bench/ (where bench/sim.py would shadow `sim`)
    import _env  # noqa: E402

    _env.setup(one_core=False)

import torch  # noqa: E402

from sim.scene import build_scene  # noqa: E402
from sim.warp_backend import DEFAULT_NCONMAX, DEFAULT_NJMAX, WarpBackend  # noqa: E402

EPISODE = 25


def _sync(wp, device) -> None:
    wp.synchronize_device(device)


def run_ours(backend: WarpBackend, actions: torch.Tensor, record: bool = False):
    """(seconds stepping, recorded targets (steps, N, J) or None)."""
    import warp as wp

    total = 0.0
    targets = None
    if record:
        targets = torch.empty(
            (len(actions), backend.num_envs, len(backend.joint_names)), device=actions.device
        )
    for t0 in range(0, len(actions), EPISODE):
        backend.reset()
        _sync(wp, backend.device)
        start = time.perf_counter()
        for t in range(t0, min(t0 + EPISODE, len(actions))):
            backend.step(actions[t])
            if record:
                targets[t] = backend.joint_targets
        _sync(wp, backend.device)
        total += time.perf_counter() - start
    return total, targets


class Bare:
    """N worlds of the same scene and a bare substep loop (graph-captured on a GPU)."""

    def __init__(self, backend: WarpBackend) -> None:
        import mujoco_warp as mjw
        import warp as wp

        self.wp, self.mjw, self.device = wp, mjw, backend.device
        self.m = backend.wp_model
        with wp.ScopedDevice(self.device):
            self.d = mjw.make_data(
                backend.model, nworld=backend.num_envs, nconmax=backend.nconmax, njmax=backend.njmax
            )
        self.n = backend.decimation
        self.ctrl = wp.to_torch(self.d.ctrl)
        self.qpos = wp.to_torch(self.d.qpos)
        self.graph = None
        if self.device.is_cuda:
            with wp.ScopedDevice(self.device):
                self._substeps()
                _sync(wp, self.device)
                with wp.ScopedCapture(device=self.device) as cap:
                    self._substeps()
                self.graph = cap.graph

    def _substeps(self) -> None:
        for _ in range(self.n):
            self.mjw.step(self.m, self.d)

    def run(self, ctrl: torch.Tensor) -> float:
        wp, total = self.wp, 0.0
        with wp.ScopedDevice(self.device):
            for t0 in range(0, len(ctrl), EPISODE):
                self.mjw.reset_data(self.m, self.d)
                self.mjw.forward(self.m, self.d)
                _sync(wp, self.device)
                start = time.perf_counter()
                for t in range(t0, min(t0 + EPISODE, len(ctrl))):
                    self.ctrl.copy_(ctrl[t])
                    if self.graph is not None:
                        wp.capture_launch(self.graph)
                    else:
                        self._substeps()
                _sync(wp, self.device)
                total += time.perf_counter() - start
        return total


def bench(envs, steps: int, repeat: int, device: str, nconmax: int, njmax: int) -> list[dict]:
    import warp as wp

    wp.config.quiet = True
    scene = build_scene()
    rows = []
    for num_envs in envs:
        start = time.perf_counter()
        backend = WarpBackend(num_envs, scene=scene, device=device, nconmax=nconmax, njmax=njmax)
        init_s = time.perf_counter() - start
        gen = torch.Generator(device=backend.torch_device).manual_seed(0)
        actions = 0.05 * torch.randn(
            (steps, num_envs, backend.num_actions), generator=gen, device=backend.torch_device
        )
        _, ctrl = run_ours(backend, actions, record=True)  # warm-up, the ctrl to replay
        overflow = int((backend.overflow != 0).sum())
        ncon = float(backend.num_contacts.float().mean())
        ours = min(run_ours(backend, actions)[0] for _ in range(repeat))
        backend.check_finite = False
        nocheck = min(run_ours(backend, actions)[0] for _ in range(repeat))
        bare = Bare(backend)
        bare.run(ctrl[: min(steps, 5)])  # warm-up
        bare_s = min(bare.run(ctrl) for _ in range(repeat))
        same = torch.allclose(bare.qpos, backend.qpos, atol=1e-4)
        rows.append(
            {
                "envs": num_envs,
                "ours_sps": num_envs * steps / ours,
                "nocheck_sps": num_envs * steps / nocheck,
                "bare_sps": num_envs * steps / bare_s,
                "ratio": bare_s / nocheck,
                "init_s": init_s,
                "overflow_worlds": overflow,
                "mean_contacts": ncon,
                "same_final_state": bool(same),
                "device": str(backend.device),
                "device_name": backend.device.name,
            }
        )
        del backend, bare
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1024, 4096])
    parser.add_argument("--steps", type=int, default=200, help="policy steps per run")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--device", default="cuda", help="a Warp device: cuda, cuda:1, cpu")
    parser.add_argument("--nconmax", type=int, default=DEFAULT_NCONMAX)
    parser.add_argument("--njmax", type=int, default=DEFAULT_NJMAX)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    rows = bench(args.envs, args.steps, args.repeat, args.device, args.nconmax, args.njmax)
    print(
        f"G1 scene on {rows[0]['device']} ({rows[0]['device_name']}), decimation 4, "
        f"nconmax {args.nconmax}, njmax {args.njmax}; env steps/s (policy steps, 4 substeps each)"
    )
    print(
        f"{'envs':>6} {'ours steps/s':>13} {'no finite check':>16} {'bare mjw.step':>14} "
        f"{'ours/bare':>10} {'init s':>7} {'overflow':>9} {'contacts':>9} {'same state':>11}"
    )
    for r in rows:
        print(
            f"{r['envs']:>6} {r['ours_sps']:>13.0f} {r['nocheck_sps']:>16.0f} "
            f"{r['bare_sps']:>14.0f} {100 * r['ratio']:>9.0f}% {r['init_s']:>7.1f} "
            f"{r['overflow_worlds']:>9} {r['mean_contacts']:>9.1f} {str(r['same_final_state']):>11}"
        )
    print(
        "ours/bare uses the no-check column; init s includes kernel compilation for the first "
        f"size; overflow: worlds out of contacts or rows ({time.perf_counter() - start:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
