"""The policy's observation layout: read from the env's named terms, JSON round trip, clear
errors, and the object-state fields against `sim.observations.object_state_b`."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from hoidata.errors import ConfigError
from hoidata.rotations_torch import quat_normalize, quat_to_rot6d
from policy.layout import OBJECT_STATE_FIELDS, PolicyLayout, layout_from_env
from sim.observations import object_state_b


def _env_like(object_terms: dict[str, slice] | None = None):
    n = 2
    obs = TensorDict(
        {
            "teacher": torch.zeros(n, 40),
            "critic": torch.zeros(n, 41),
            "student": torch.zeros(n, 20 + 12),
            "depth": torch.zeros(n, 1, 36, 64),
            "object_state": torch.zeros(n, 15),
        },
        batch_size=[n],
    )
    layout = {
        "teacher": {"a": slice(0, 40)},
        "critic": {"a": slice(0, 41)},
        "student": {
            "proprio_history": slice(0, 10),
            "object_template": slice(10, 22),
            "velocity_command": slice(22, 25),
            "contact_phase": slice(25, 26),
            "previous_actions": slice(26, 32),
        },
        "object_state": object_terms or {"object_state": slice(0, 15)},
    }
    return obs, layout


def test_layout_from_named_terms_and_json_round_trip():
    obs, layout = _env_like()
    lay = layout_from_env(obs, layout, object_state_frame="root")
    assert lay.prop_ranges == ((0, 10), (22, 32))  # everything but the template, merged
    assert lay.prop_dim == 20 and lay.template_range == (10, 22) and lay.template_points == 4
    assert lay.critic_group == "critic" and lay.critic_dim == 41
    assert lay.object_pos_range == (0, 3) and lay.object_rot6d_range == (3, 9)
    again = PolicyLayout.from_dict(json.loads(json.dumps(lay.to_dict())))
    assert again == lay
    # separate position and orientation terms are used where the env has them
    obs, layout = _env_like(
        {"object_rot6d": slice(0, 6), "object_pos": slice(6, 9), "rest": slice(9, 15)}
    )
    lay = layout_from_env(obs, layout)
    assert lay.object_pos_range == (6, 9) and lay.object_rot6d_range == (0, 6)


def test_layout_errors_name_the_group_and_term():
    obs, layout = _env_like()
    del layout["student"]["object_template"]
    with pytest.raises(ConfigError, match="no term 'object_template'"):
        layout_from_env(obs, layout)
    obs, layout = _env_like({"object_state": slice(0, 12)})
    with pytest.raises(ConfigError, match="12 wide"):
        layout_from_env(obs, layout)
    obs, layout = _env_like()
    del obs["object_state"]
    with pytest.raises(ConfigError, match="no group 'object_state'"):
        layout_from_env(obs, layout)


def test_object_state_fields_match_the_task_function():
    g = torch.Generator().manual_seed(0)
    root_q, obj_q = quat_normalize(torch.randn(2, 3, 4, generator=g))
    root_p, obj_p, lin, ang = torch.randn(4, 3, 3, generator=g)
    s = object_state_b(root_p, root_q, obj_p, obj_q, lin, ang)
    assert s.shape == (3, 15)
    f = OBJECT_STATE_FIELDS
    from hoidata.rotations_torch import quat_apply_inverse, quat_conj, quat_mul

    torch.testing.assert_close(s[:, slice(*f["pos"])], quat_apply_inverse(root_q, obj_p - root_p))
    torch.testing.assert_close(
        s[:, slice(*f["rot6d"])], quat_to_rot6d(quat_mul(quat_conj(root_q), obj_q))
    )
    torch.testing.assert_close(s[:, slice(*f["lin_vel"])], quat_apply_inverse(root_q, lin))
    torch.testing.assert_close(s[:, slice(*f["ang_vel"])], quat_apply_inverse(root_q, ang))
