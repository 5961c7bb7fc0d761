"""What every simulation backend shares: the scene's sizes and names.

`CpuBackend` (`sim.cpu_backend`) and `WarpBackend` (`sim.warp_backend`) derive from
`BackendBase`; the task (`sim.task`) uses only this and `reset`, `step`, `step_targets`,
`state()` (a `sim.state.SimState`) and `apply_push`.
"""

from __future__ import annotations

from hoidata.errors import ConfigError
from sim.scene import SimScene


class BackendBase:
    """Sizes and names from `self.scene` (a `SimScene`) and `self.body_names`."""

    accepts_torch: bool = False
    """Whether `reset`, `step` and `apply_push` take torch tensors on the backend's device
    (so the task keeps them there) rather than numpy arrays."""
    scene: SimScene
    body_names: tuple[str, ...]
    """The B bodies of the state's body axis: MuJoCo order without the world body."""

    @property
    def num_actions(self) -> int:
        """A = 23."""
        return len(self.scene.action_joint_ids)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The J = 29 actuated joints, model order."""
        return self.scene.joint_names

    @property
    def action_joint_names(self) -> tuple[str, ...]:
        """The A = 23 joints of the action, model order without the wrists."""
        return self.scene.action_joint_names

    @property
    def step_dt_s(self) -> float:
        """Seconds of simulated time per `step` (0.02 s)."""
        return self.scene.policy_dt_s

    def body_index(self, name: str) -> int:
        """Index of a body in the B axis (MuJoCo body id - 1)."""
        if name not in self.body_names:
            raise ConfigError(f"no body '{name}'; bodies: {', '.join(self.body_names)}")
        return self.body_names.index(name)
