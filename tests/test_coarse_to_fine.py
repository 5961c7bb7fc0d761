"""The batched solver's coarse-to-fine pass in time: which frames the coarse pass solves,
how its solution reaches every frame, and the settings' checks (fast; the solver's
results are checked in tests/test_retarget.py and tests/test_robustness.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hoidata.errors import ConfigError
from hoidata.rotations import quat_angle_between, quat_from_axis_angle, quat_mul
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
def test_interpolation_keeps_the_coarse_frames_and_is_a_cubic_between(t_count, stride, seed):
    """On the coarse frames the coarse solution; between them a Catmull-Rom spline: exact
    for lines everywhere, and for parabolas on every interval whose ends have evenly spaced
    neighbours (the centred slopes are then the true ones); unit root quaternions."""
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
    t = np.arange(t_count, dtype=np.float64)
    a, b, c = rng.normal(size=(3, 5))
    line = a + np.outer(t, b)  # (T, 5) joint angles along lines
    q_line = q_coarse.copy()
    q_line[:, 7:] = line[frames]
    np.testing.assert_allclose(interpolate_frames(q_line, frames, t_count)[:, 7:], line,
                               atol=1e-9)  # fmt: skip
    parabola = line + np.outer((t / t_count) ** 2, c)
    q_par = q_coarse.copy()
    q_par[:, 7:] = parabola[frames]
    got = interpolate_frames(q_par, frames, t_count)[:, 7:]
    gaps = np.diff(frames)
    for i in range(1, len(frames) - 2):
        if gaps[i - 1] == gaps[i] == gaps[i + 1]:
            span = slice(frames[i], frames[i + 1] + 1)
            np.testing.assert_allclose(got[span], parabola[span], atol=1e-9)


def test_interpolation_of_a_steady_turn_stays_on_it():
    """A root turning at a steady rate about a fixed axis (0.3 rad a coarse step): the
    frames between the coarse ones stay within 1e-3 rad of the turn."""
    frames = coarse_frames(41, 2)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    q_true = np.zeros((41, 7))
    q_true[:, 3:7] = quat_from_axis_angle(np.tile(axis, (41, 1)), 0.15 * np.arange(41))
    q = interpolate_frames(q_true[frames], frames, 41)
    assert quat_angle_between(q[:, 3:7], q_true[:, 3:7]).max() < 1e-3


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
