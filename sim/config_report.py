"""The resolved task configuration of a training stage, as `vaic sim config` prints it.

`resolved_config(stage, object_kind)` gives a JSON-able dict that reviewers and tests hold
against the paper's tables:

- `rewards`: {term: {"weight", "paper_weight", "section", "params"}} (`tab:rewards`; a
  penalty's weight is its magnitude);
- `randomization`: {row: [low, high]} in the table's units (`tab:domain_rand`) for the
  object's kind, `push_min_interval_s` a number; rows of our own follow, and
  `randomization_settings` holds the non-range settings;
- `observations`: {group: {"width": n, "terms": {term: [start, stop]}, "noise": {term:
  sigma}}} (`tab:obs_space`), the layout `TrackingEnv.observation_layout` has;
- `policy_hz`, `stage`, `object`, `depth_zero_fill`.

The observation layout does not depend on the object (its state, template points and
dynamics columns have fixed widths), so it is computed on the robot-only scene.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from commands.stream import POLICY_FPS
from hoidata.errors import ConfigError
from sim import observations as obs_terms
from sim import rewards as rw
from sim.randomization import RandomizationConfig, model_info, privileged_vector, sample_params
from sim.scene import SceneConfig, build_scene

#: The randomization rows `tab:domain_rand` has, in its order (wheel rows by kind).
TABLE_ROWS = (
    "link_mass_scale",
    "com_offset_m",
    "static_friction",
    "dynamic_friction",
    "joint_pos_offset_rad",
    "kp_scale",
    "kd_scale",
    "action_delay_ms",
    "object_dynamic_friction",
    "object_static_to_dynamic_ratio",
    "object_restitution",
    "object_mass_kg",
    "wheel_mass_kg",
    "wheel_joint_friction_nm",
    "wheel_joint_damping",
    "wheel_armature_kg_m2",
    "object_scale",
    "terrain_scale",
    "push_force_weight_frac",
    "push_min_interval_s",
)
OUR_ROWS = ("joint_armature_scale", "push_extra_interval_s")
SETTINGS = ("push_duration_s", "redraw_per_episode")
OBJECT_KINDS = ("box", "cart", "skateboard")


def observation_layout(cfg, scene=None) -> tuple[dict[str, dict[str, slice]], tuple]:
    """({group: {term: slice}}, the declared terms) of a `TaskConfig` on `scene` (default:
    the robot-only scene), as `TrackingEnv` builds them."""
    scene = scene if scene is not None else build_scene(SceneConfig())
    info = model_info(scene)
    params = sample_params(RandomizationConfig.disabled(), info, np.random.default_rng(0), 1)
    _, names = privileged_vector(params)
    scan = obs_terms.height_scan_points_b(*cfg.height_scan_m)
    dims = obs_terms.ObsDims(
        num_joints=len(scene.joint_names),
        num_actions=scene.num_actions,
        num_bodies=len(scene.robot_body_ids),
        num_future=len(cfg.future_steps),
        num_points=cfg.template_points,
        history_steps=cfg.history_steps,
        action_history=cfg.action_history,
        num_effectors=obs_terms.NUM_EFFECTORS,
        num_dynamics=len(names),
        num_scan=scan.shape[0],
    )
    terms = obs_terms.observation_terms(
        dims,
        student_proprio_sigma=cfg.student_proprio_noise,
        student_ang_vel_sigma=cfg.student_ang_vel_noise,
        teacher_object_sigma=cfg.teacher_object_noise,
        teacher_contact_sigma=cfg.teacher_contact_noise,
    )
    layout = obs_terms.layout_of(terms)
    layout["depth"] = {"depth": slice(0, cfg.depth.height * cfg.depth.width)}
    layout["critic"] = layout["teacher"]
    return layout, terms


def resolved_config(stage: int, object_kind: str = "box") -> dict:
    """The resolved configuration of `training_config(stage, object_kind=...)` (module doc)."""
    from sim.task import training_config

    if object_kind not in OBJECT_KINDS:
        raise ConfigError(f"unknown object kind '{object_kind}'; kinds: {', '.join(OBJECT_KINDS)}")
    cfg = training_config(stage, object_kind=object_kind)
    dr = cfg.randomization
    assert dr is not None
    table = dr.table()
    rand = {k: table[k] for k in TABLE_ROWS if table[k] is not None}
    rand |= {k: table[k] for k in OUR_ROWS if table[k] is not None}
    layout, terms = observation_layout(cfg)
    noise: dict[str, dict[str, float]] = {}
    for t in terms:
        noise.setdefault(t.group, {})[t.name] = t.noise_sigma
    observations = {
        g: {
            "width": max(s.stop for s in tl.values()),
            "terms": {k: [s.start, s.stop] for k, s in tl.items()},
            "noise": noise.get("teacher" if g == "critic" else g, {}),
        }
        for g, tl in layout.items()
    }
    observations["depth"]["shape"] = [1, cfg.depth.height, cfg.depth.width]
    return {
        "stage": stage,
        "object": object_kind,
        "policy_hz": POLICY_FPS,
        "depth_zero_fill": cfg.depth.zero_fill,
        "action": {
            "target": "q_target = q_t + action_scale * a (appendix, Action Space)",
            "scale_effort_fraction": cfg.action_scale_effort_fraction,
            "action_scale": "effort_limit / kp * scale_effort_fraction per joint (docs/sim.md)",
        },
        "rewards": rw.reward_table(cfg.rewards, cfg.reward_params),
        "randomization": rand,
        "randomization_settings": {k: table[k] for k in SETTINGS},
        "observations": observations,
        "noise_sigma": {
            "student_proprio": cfg.student_proprio_noise,
            "student_ang_vel": cfg.student_ang_vel_noise,
            "teacher_object": cfg.teacher_object_noise,
            "teacher_contact": cfg.teacher_contact_noise,
        },
        "reward_params": dataclasses.asdict(cfg.reward_params),
    }
