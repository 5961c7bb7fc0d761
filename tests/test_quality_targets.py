"""The retargeting quality targets, asserted on the shared OMOMO clip with the default
(batched, object-aware) method, measured on the G1's collision geoms by MuJoCo.

holosoma's published retarget of this clip, measured the same way: ground penetration
1.7 cm, foot drag 11.6 %, stance slip 18.8 cm/s, hand-object penetration 2.4 cm,
self-penetration 1.1 cm, contact kept 0.97, mean joint jerk 202 rad/s^3."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow

HOLOSOMA_JERK_RADPS3 = 202.0


@pytest.fixture(scope="module")
def report(omomo_report):
    return omomo_report


def test_ground_penetration(report):
    assert report.ground_penetration_max_m <= 0.005
    assert report.ground_penetration_frames_over_1cm == 0.0


def test_feet_do_not_drag_or_float(report):
    assert report.foot_drag_share <= 0.02
    assert report.stance_slip_mps <= 0.02  # the limit (the report's target: 3 cm/s)
    assert report.both_feet_airborne_share <= 0.02  # the human never jumps in this clip


def test_hand_object_penetration(report):
    assert report.hand_object_penetration_max_m <= 0.005


def test_self_penetration(report):
    assert report.self_penetration_max_m <= 0.005


def test_contact_kept(report):
    assert report.contact_frames > 100
    assert report.contact_kept >= 0.98
    assert report.contact_kept_left >= 0.98 and report.contact_kept_right >= 0.98


def test_jerk_below_holosoma(report):
    assert report.joint_jerk_mean_radps3 < HOLOSOMA_JERK_RADPS3


def test_joint_limits(report):
    assert report.joint_limit_violation_frames == 0


def test_keypoints_tracked(report):
    assert report.keypoint_error_mean_m < 0.06
