"""Which observation columns each network reads, from the env's `observation_layout`.

The task env (contract C1) names every term of every observation group:
`env.observation_layout[group][term] -> slice`. The policy never counts offsets; it asks
the layout for the terms it needs and keeps plain (start, stop) ranges, so the layout is
JSON (stored in checkpoints and exported files) and the models are built from it alone.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from hoidata.errors import ConfigError

#: The fields of `sim.observations.object_state_b` (position, 6D orientation, linear and
#: angular velocity, all in the root frame): used where the env's object-state group holds
#: that vector as one term (tests/test_policy_layout.py checks it against the function).
OBJECT_STATE_FIELDS = {"pos": (0, 3), "rot6d": (3, 9), "lin_vel": (9, 12), "ang_vel": (12, 15)}


@dataclasses.dataclass(frozen=True)
class LayoutNames:
    """The group and term names the policy looks up in the env's observation layout."""

    teacher_group: str = "teacher"
    """Privileged observations: the teacher's encoder input."""
    critic_group: str = "critic"
    """The critic's observations; the teacher group where the env has no such group."""
    student_group: str = "student"
    """Deployable observations: proprioception history, previous actions, commands, template."""
    depth_group: str = "depth"
    """The depth image (N, 1, H, W), zeros in stage 1."""
    object_state_group: str = "object_state"
    """The clean object state s_obj the Object Adapter predicts (supervision only)."""
    template_term: str = "object_template"
    """The student group's canonical template P (object frame, 3P flattened)."""
    object_pos_term: str = "object_pos"
    """The object position in the object-state group (its frame: the group's frame)."""
    object_rot6d_term: str = "object_rot6d"
    """The object orientation (6D) in the object-state group."""
    object_state_term: str = "object_state"
    """Where the group has no separate position and orientation terms: the one term holding
    `sim.observations.object_state_b`'s vector (see `OBJECT_STATE_FIELDS`)."""


@dataclasses.dataclass(frozen=True)
class PolicyLayout:
    """Widths and column ranges of the observations the networks read (JSON-able)."""

    teacher_dim: int
    critic_dim: int
    student_dim: int
    depth_shape: tuple[int, int, int]
    object_state_dim: int
    prop_ranges: tuple[tuple[int, int], ...]
    """Columns of the student group that are proprioception, previous actions and commands
    (everything but the template)."""
    template_range: tuple[int, int]
    """Columns of the student group holding the template P (3P)."""
    object_pos_range: tuple[int, int]
    object_rot6d_range: tuple[int, int]
    critic_group: str
    names: LayoutNames = LayoutNames()
    object_state_frame: str = ""
    """What the env says the object state's frame is (recorded in exported files)."""

    @property
    def prop_dim(self) -> int:
        return sum(b - a for a, b in self.prop_ranges)

    @property
    def template_points(self) -> int:
        a, b = self.template_range
        return (b - a) // 3

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> PolicyLayout:
        d = dict(d)
        d["names"] = LayoutNames(**d.get("names", {}))
        for k in ("template_range", "object_pos_range", "object_rot6d_range", "depth_shape"):
            d[k] = tuple(d[k])
        d["prop_ranges"] = tuple(tuple(r) for r in d["prop_ranges"])
        return cls(**d)


def _term(layout: Mapping, group: str, term: str) -> tuple[int, int]:
    if group not in layout:
        raise ConfigError(
            f"the env's observation_layout has no group {group!r} (groups: {', '.join(layout)})"
        )
    terms = layout[group]
    if term not in terms:
        raise ConfigError(
            f"the env's observation_layout[{group!r}] has no term {term!r} "
            f"(terms: {', '.join(terms)})"
        )
    s = terms[term]
    return int(s.start), int(s.stop)


def _object_pose_ranges(
    layout: Mapping, names: LayoutNames
) -> tuple[tuple[int, int], tuple[int, int]]:
    terms = layout.get(names.object_state_group, {})
    if names.object_pos_term in terms and names.object_rot6d_term in terms:
        return (
            _term(layout, names.object_state_group, names.object_pos_term),
            _term(layout, names.object_state_group, names.object_rot6d_term),
        )
    a, b = _term(layout, names.object_state_group, names.object_state_term)
    if b - a != 15:
        raise ConfigError(
            f"the object-state term {names.object_state_term!r} is {b - a} wide; expected the 15 "
            f"of sim.observations.object_state_b, or separate {names.object_pos_term!r} and "
            f"{names.object_rot6d_term!r} terms"
        )
    f = OBJECT_STATE_FIELDS
    return (a + f["pos"][0], a + f["pos"][1]), (a + f["rot6d"][0], a + f["rot6d"][1])


def _merge(ranges: list[tuple[int, int]]) -> tuple[tuple[int, int], ...]:
    out: list[tuple[int, int]] = []
    for a, b in sorted(ranges):
        if out and out[-1][1] == a:
            out[-1] = (out[-1][0], b)
        else:
            out.append((a, b))
    return tuple(out)


def layout_from_env(
    obs: Mapping,
    observation_layout: Mapping,
    names: LayoutNames = LayoutNames(),
    object_state_frame: str = "",
) -> PolicyLayout:
    """The policy's layout from the env's observations (one step, for the widths) and its
    `observation_layout`. Raises ConfigError naming a missing group or term."""
    for g in (
        names.teacher_group,
        names.student_group,
        names.depth_group,
        names.object_state_group,
    ):
        if g not in obs:
            raise ConfigError(
                f"the env's observations have no group {g!r} (groups: {', '.join(obs.keys())})"
            )
    critic = names.critic_group if names.critic_group in obs else names.teacher_group
    tpl = _term(observation_layout, names.student_group, names.template_term)
    student_dim = int(obs[names.student_group].shape[-1])
    prop = [
        (int(s.start), int(s.stop))
        for t, s in observation_layout[names.student_group].items()
        if t != names.template_term
    ]
    if (tpl[1] - tpl[0]) % 3:
        raise ConfigError(f"the student's {names.template_term!r} term is not 3P wide: {tpl}")
    pos, rot6d = _object_pose_ranges(observation_layout, names)
    depth = tuple(int(x) for x in obs[names.depth_group].shape[1:])
    if len(depth) != 3:
        raise ConfigError(
            f"the depth group must be (N, C, H, W), got {tuple(obs[names.depth_group].shape)}"
        )
    return PolicyLayout(
        teacher_dim=int(obs[names.teacher_group].shape[-1]),
        critic_dim=int(obs[critic].shape[-1]),
        student_dim=student_dim,
        depth_shape=depth,  # type: ignore[arg-type]
        object_state_dim=int(obs[names.object_state_group].shape[-1]),
        prop_ranges=_merge(prop),
        template_range=tpl,
        object_pos_range=pos,
        object_rot6d_range=rot6d,
        critic_group=critic,
        names=names,
        object_state_frame=object_state_frame,
    )
