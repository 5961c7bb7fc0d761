"""The batched solver's coarse-to-fine pass in time: which frames the coarse pass solves,
how its solution reaches every frame, and the settings' checks (fast; the solver's
results are checked in tests/test_retarget.py and tests/test_robustness.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hoidata.errors import ConfigError
from hoidata.rotations import quat_angle_between, quat_from_axis_angle, quat_mul, quat_slerp
from retarget.config import SolverConfig
from retarget.solver import coarse_frames, interpolate_frames


@given(st.integers(1, 400), st.integers(1, 5))
def test_coarse_frames_are_every_strideth_and_the_last(t_count, stride):
    frames = coarse_frames(t_count, stride)
    assert frames[0] == 0 and frames[-1] == t_count - 1
    assert np.all(np.diff(frames) >= 1) and np.all(np.diff(frames) <= stride)
    np.testing.assert_array_equal(frames[frames % stride == 0], np.arange(0, t_count, stride))
    assert set(frames) - set(range(0, t_count, stride)) <= {t_count - 1}


def _random_q(rng, count):
    """A root turning by up to 0.9 rad about a random axis per coarse frame."""
    axis = rng.normal(size=(count, 3))
    turns = quat_from_axis_angle(
        axis / np.linalg.norm(axis, axis=-1, keepdims=True), rng.uniform(-0.9, 0.9, count)
    )
    quat = np.empty((count, 4))
    quat[0] = turns[0]
    for k in range(1, count):
        quat[k] = quat_mul(quat[k - 1], turns[k])
    quat *= rng.choice([-1.0, 1.0], size=(count, 1))  # either sign of each
    return np.concatenate(
        [rng.normal(size=(count, 3)), quat, rng.uniform(-1.0, 1.0, size=(count, 5))], axis=1
    )


@settings(max_examples=50, deadline=None)
@given(st.integers(5, 120), st.integers(2, 4), st.integers(0, 2**31 - 1))
def test_interpolation_keeps_the_coarse_frames_and_is_linear_between(t_count, stride, seed):
    rng = np.random.default_rng(seed)
    frames = coarse_frames(t_count, stride)
    q_coarse = _random_q(rng, len(frames))
    q = interpolate_frames(q_coarse, frames, t_count)
    assert q.shape == (t_count, q_coarse.shape[1])
    # on the coarse frames: the coarse solution (the quaternion up to its sign)
    np.testing.assert_allclose(q[frames][:, :3], q_coarse[:, :3], atol=1e-12)
    np.testing.assert_allclose(q[frames][:, 7:], q_coarse[:, 7:], atol=1e-12)
    assert np.all(quat_angle_between(q[frames][:, 3:7], q_coarse[:, 3:7]) < 1e-6)
    np.testing.assert_allclose(np.linalg.norm(q[:, 3:7], axis=-1), 1.0, atol=1e-12)
    # between them: linear in positions and angles, the quaternion near the slerp
    for a, b in zip(frames[:-1], frames[1:], strict=True):
        for t in range(a + 1, b):
            s = (t - a) / (b - a)
            np.testing.assert_allclose(q[t, 7:], (1 - s) * q[a, 7:] + s * q[b, 7:], atol=1e-12)
            slerp = quat_slerp(q[a, 3:7], q[b, 3:7], np.array(s))
            # (normalized lerp: within 0.005 rad of the slerp for turns of <= 0.9 rad)
            assert quat_angle_between(q[t, 3:7], slerp) < 5e-3


def test_interpolation_takes_the_short_way_round():
    """q and -q are the same rotation: a sign flip between coarse frames must not make
    the frames between them turn the long way."""
    frames = np.array([0, 2])
    q_coarse = np.zeros((2, 7))
    q_coarse[0, 3:7] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(0.1))
    q_coarse[1, 3:7] = -quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(0.3))
    q = interpolate_frames(q_coarse, frames, 3)
    mid = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(0.2))
    assert quat_angle_between(q[1, 3:7], mid) < 1e-9


@pytest.mark.parametrize(
    "field, value",
    [("coarse_stride", 0), ("iterations", 0), ("fine_iterations", -1), ("max_iterations", -2)],
)
def test_bad_solver_settings_name_the_field(field, value):
    with pytest.raises(ConfigError, match=f"batch.{field} must be"):
        SolverConfig(**{field: value})
