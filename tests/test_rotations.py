"""Rotations: quaternion/matrix conversions, products, slerp, logs and frames (wxyz)."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from hoidata.rotations import (
    frame_from_axes,
    mat_to_quat,
    quat_angle_between,
    quat_apply,
    quat_conj,
    quat_from_axis_angle,
    quat_from_yaw,
    quat_log,
    quat_mul,
    quat_normalize,
    quat_slerp,
    quat_to_mat,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
    yaw_of_quat,
)

SETTINGS = settings(max_examples=50, deadline=None)

coord = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(coord, coord, coord).map(np.array)
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@st.composite
def unit_quats(draw) -> np.ndarray:
    q = np.array(draw(st.tuples(coord, coord, coord, coord)))
    assume(np.linalg.norm(q) > 0.1)
    return q / np.linalg.norm(q)


@st.composite
def unit_vecs(draw) -> np.ndarray:
    v = draw(vec3)
    assume(np.linalg.norm(v) > 0.1)
    return v / np.linalg.norm(v)


def assert_same_rotation(a: np.ndarray, b: np.ndarray, atol: float = 1e-9) -> None:
    """Equal as rotations: q and -q are the same rotation."""
    sign = 1.0 if np.dot(a, b) >= 0 else -1.0
    np.testing.assert_allclose(a, sign * b, atol=atol)


# -- conversions --------------------------------------------------------------------------


@SETTINGS
@given(unit_quats())
def test_quat_to_mat_is_a_proper_rotation(q):
    m = quat_to_mat(q)
    assert m.shape == (3, 3)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)


@SETTINGS
@given(unit_quats())
def test_mat_to_quat_round_trip_up_to_sign(q):
    back = mat_to_quat(quat_to_mat(q))
    np.testing.assert_allclose(np.linalg.norm(back), 1.0, atol=1e-12)
    assert back[0] >= 0
    assert_same_rotation(back, q, atol=1e-9)
    np.testing.assert_allclose(quat_to_mat(back), quat_to_mat(q), atol=1e-9)


def test_mat_to_quat_is_batched_and_covers_every_branch():
    # Rotations by pi about x, y, z exercise the three trace <= 0 branches.
    quats = np.array(
        [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
            quat_normalize([0.1, 0.9, 0.3, -0.2]),
            quat_normalize([0.1, -0.2, 0.9, 0.3]),
            quat_normalize([0.1, 0.3, -0.2, 0.9]),
        ]
    ).reshape(7, 1, 4)
    back = mat_to_quat(quat_to_mat(quats))
    assert back.shape == (7, 1, 4)
    for a, b in zip(back.reshape(-1, 4), quats.reshape(-1, 4), strict=True):
        assert_same_rotation(a, b)


def test_quat_to_mat_normalizes_its_input():
    np.testing.assert_allclose(quat_to_mat([2.0, 0.0, 0.0, 0.0]), np.eye(3), atol=1e-15)


@SETTINGS
@given(unit_quats())
def test_xyzw_wxyz_round_trip(q):
    xyzw = wxyz_to_xyzw(q)
    np.testing.assert_array_equal(xyzw, [q[1], q[2], q[3], q[0]])
    np.testing.assert_array_equal(xyzw_to_wxyz(xyzw), q)


def test_known_value_90_deg_about_z():
    c = np.cos(np.pi / 4)
    q_wxyz = np.array([c, 0.0, 0.0, c])
    np.testing.assert_allclose(quat_apply(q_wxyz, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(quat_to_mat(q_wxyz) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(wxyz_to_xyzw(q_wxyz), [0.0, 0.0, c, c])
    np.testing.assert_allclose(xyzw_to_wxyz([0.0, 0.0, c, c]), q_wxyz)
    np.testing.assert_allclose(quat_from_axis_angle([0.0, 0.0, 1.0], np.pi / 2), q_wxyz, atol=1e-15)
    np.testing.assert_allclose(quat_from_yaw(np.pi / 2), q_wxyz, atol=1e-15)


# -- algebra ------------------------------------------------------------------------------


@SETTINGS
@given(unit_quats(), unit_quats())
def test_quat_mul_matches_matrix_product(a, b):
    np.testing.assert_allclose(
        quat_to_mat(quat_mul(a, b)), quat_to_mat(a) @ quat_to_mat(b), atol=1e-12
    )


@SETTINGS
@given(unit_quats(), vec3)
def test_quat_apply_matches_matrix(q, v):
    np.testing.assert_allclose(quat_apply(q, v), quat_to_mat(q) @ v, atol=1e-12)


def test_quat_apply_broadcasts():
    qs = quat_from_yaw(np.array([0.0, np.pi / 2, np.pi]))
    out = quat_apply(qs, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(out, [[1, 0, 0], [0, 1, 0], [-1, 0, 0]], atol=1e-15)


@SETTINGS
@given(unit_quats(), vec3)
def test_quat_conj_inverts(q, v):
    np.testing.assert_allclose(quat_mul(q, quat_conj(q)), IDENTITY, atol=1e-12)
    np.testing.assert_allclose(quat_mul(quat_conj(q), q), IDENTITY, atol=1e-12)
    np.testing.assert_allclose(quat_apply(quat_conj(q), quat_apply(q, v)), v, atol=1e-12)


def test_quat_conj_does_not_modify_its_input():
    q = np.array([0.5, 0.5, 0.5, 0.5])
    quat_conj(q)
    np.testing.assert_array_equal(q, [0.5, 0.5, 0.5, 0.5])


# -- slerp --------------------------------------------------------------------------------


@SETTINGS
@given(unit_quats(), unit_quats())
def test_slerp_endpoints(a, b):
    assert_same_rotation(quat_slerp(a, b, 0.0), a, atol=1e-9)
    assert_same_rotation(quat_slerp(a, b, 1.0), b, atol=1e-9)


@SETTINGS
@given(unit_quats(), unit_quats(), st.floats(0.0, 1.0))
def test_slerp_angles_are_proportional(a, b, t):
    total = quat_angle_between(a, b)
    q = quat_slerp(a, b, t)
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=1e-12)
    np.testing.assert_allclose(quat_angle_between(a, q), t * total, atol=1e-6)
    np.testing.assert_allclose(quat_angle_between(q, b), (1 - t) * total, atol=1e-6)


@SETTINGS
@given(unit_quats(), unit_quats())
def test_slerp_midpoint_is_half_angle(a, b):
    total = quat_angle_between(a, b)
    mid = quat_slerp(a, b, 0.5)
    np.testing.assert_allclose(quat_angle_between(a, mid), total / 2, atol=1e-6)
    np.testing.assert_allclose(quat_angle_between(mid, b), total / 2, atol=1e-6)


@SETTINGS
@given(unit_quats(), unit_quats(), st.floats(0.0, 1.0))
def test_slerp_takes_the_shortest_path(a, b, t):
    # -b is the same rotation as b: the interpolation must not depend on the sign.
    assert_same_rotation(quat_slerp(a, -b, t), quat_slerp(a, b, t), atol=1e-9)
    assert_same_rotation(quat_slerp(-a, b, t), quat_slerp(a, b, t), atol=1e-9)
    # The path is never longer than pi (the longest geodesic between rotations).
    assert quat_angle_between(a, b) <= np.pi + 1e-12


def test_slerp_known_midpoint():
    a = IDENTITY
    b = quat_from_yaw(np.pi / 2)
    np.testing.assert_allclose(quat_slerp(a, b, 0.5), quat_from_yaw(np.pi / 4), atol=1e-12)
    # A long way round from b's negation still goes the short way.
    np.testing.assert_allclose(
        np.abs(quat_slerp(a, -b, 0.5)), np.abs(quat_from_yaw(np.pi / 4)), atol=1e-12
    )


def test_slerp_of_equal_quaternions_is_that_quaternion():
    q = quat_normalize([0.3, -0.1, 0.8, 0.2])
    out = quat_slerp(q, q, np.array([0.0, 0.3, 1.0]))
    np.testing.assert_allclose(out, np.broadcast_to(q, (3, 4)), atol=1e-12)


# -- yaw, log, angles ---------------------------------------------------------------------


@SETTINGS
@given(st.floats(-np.pi + 1e-6, np.pi - 1e-6))
def test_yaw_of_quat_from_yaw(yaw):
    np.testing.assert_allclose(yaw_of_quat(quat_from_yaw(yaw)), yaw, atol=1e-9)


@SETTINGS
@given(st.floats(-20.0, 20.0))
def test_yaw_of_quat_from_yaw_wraps(yaw):
    got = yaw_of_quat(quat_from_yaw(yaw))
    assert -np.pi - 1e-12 <= got <= np.pi + 1e-12
    diff = np.angle(np.exp(1j * (got - yaw)))
    np.testing.assert_allclose(diff, 0.0, atol=1e-9)


@SETTINGS
@given(unit_quats())
def test_quat_log_norm_is_angle_from_identity(q):
    rv = quat_log(q)
    angle = np.linalg.norm(rv)
    assert 0.0 <= angle <= np.pi + 1e-12
    np.testing.assert_allclose(angle, quat_angle_between(IDENTITY, q), atol=1e-6)
    # The rotation vector rebuilds the rotation.
    if angle > 1e-9:
        assert_same_rotation(quat_from_axis_angle(rv / angle, angle), q, atol=1e-9)


@SETTINGS
@given(unit_vecs(), st.floats(-3.0, 3.0))
def test_quat_log_of_axis_angle(axis, angle):
    rv = quat_log(quat_from_axis_angle(axis, angle))
    np.testing.assert_allclose(rv, axis * angle, atol=1e-9)


def test_quat_log_of_identity_is_zero():
    np.testing.assert_array_equal(quat_log(IDENTITY), [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(quat_log(-IDENTITY), [0.0, 0.0, 0.0])


@SETTINGS
@given(unit_quats(), unit_quats())
def test_angle_between_is_symmetric_and_sign_blind(a, b):
    ang = quat_angle_between(a, b)
    np.testing.assert_allclose(ang, quat_angle_between(b, a), atol=1e-12)
    np.testing.assert_allclose(ang, quat_angle_between(a, -b), atol=1e-12)
    rel = quat_mul(quat_conj(a), b)
    np.testing.assert_allclose(ang, np.linalg.norm(quat_log(rel)), atol=1e-6)


# -- frames -------------------------------------------------------------------------------


@SETTINGS
@given(unit_vecs(), vec3)
def test_frame_from_axes_is_right_handed_orthonormal(z_dir, x_hint):
    z_hint = 2.5 * z_dir
    assume(np.linalg.norm(np.cross(x_hint, z_dir)) > 0.1)
    m = frame_from_axes(x_hint, z_hint)
    np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, atol=1e-12)
    np.testing.assert_allclose(m[:, 2], z_dir, atol=1e-12)
    # The x axis lies in the plane of x_hint and z, on x_hint's side.
    assert np.dot(m[:, 0], x_hint) > 0
    np.testing.assert_allclose(np.dot(np.cross(x_hint, z_dir), m[:, 0]), 0.0, atol=1e-12)


def test_frame_from_axes_batched_known_value():
    x_hints = np.array([[1.0, 0.0, 0.3], [0.0, 1.0, 0.0]])
    z_hints = np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 1.0]])
    m = frame_from_axes(x_hints, z_hints)
    assert m.shape == (2, 3, 3)
    np.testing.assert_allclose(m[0], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(m[1], quat_to_mat(quat_from_yaw(np.pi / 2)), atol=1e-15)


# -- derivative ---------------------------------------------------------------------------


@SETTINGS
@given(unit_vecs(), st.floats(-5.0, 5.0), vec3)
def test_angular_velocity_finite_difference(axis, w, v):
    h = 1e-6

    def rotated(t: float) -> np.ndarray:
        return quat_apply(quat_from_axis_angle(axis, w * t), v)

    deriv = (rotated(h) - rotated(-h)) / (2 * h)
    np.testing.assert_allclose(deriv, w * np.cross(axis, v), atol=1e-6)
