"""Property tests for frames and rotations."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from blimp.frames import (
    R_body_world,
    R_world_body,
    R_world_body_from_quat,
    euler_from_quat,
    euler_from_R_world_body,
    flu_to_frd,
    geodetic_to_ned,
    ned_to_geodetic,
    quat_from_euler,
    skew,
    wrap_pi,
)

roll = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
pitch = st.floats(-math.pi / 2 + 1e-2, math.pi / 2 - 1e-2)
yaw = st.floats(-math.pi + 1e-3, math.pi - 1e-3)
vec = st.tuples(*[st.floats(-100, 100)] * 3)


@given(roll, pitch, yaw)
def test_rotation_is_orthonormal_and_matches_quaternion(r: float, p: float, y: float) -> None:
    R = R_world_body(r, p, y)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == __import__("pytest").approx(1.0)
    q = quat_from_euler(r, p, y)
    np.testing.assert_allclose(R_world_body_from_quat(q), R, atol=1e-12)
    np.testing.assert_allclose(R_body_world(r, p, y), R.T, atol=1e-15)


@given(roll, pitch, yaw)
def test_euler_round_trips(r: float, p: float, y: float) -> None:
    for back in (euler_from_R_world_body(R_world_body(r, p, y)), euler_from_quat(quat_from_euler(r, p, y))):
        assert abs(wrap_pi(back[0] - r)) < 1e-9
        assert abs(back[1] - p) < 1e-9
        assert abs(wrap_pi(back[2] - y)) < 1e-9


@given(vec, vec)
def test_skew_is_cross_product(a: tuple[float, float, float], b: tuple[float, float, float]) -> None:
    np.testing.assert_allclose(skew(a) @ np.asarray(b), np.cross(a, b), atol=1e-9)


def test_yaw_rotates_body_forward_to_east() -> None:
    np.testing.assert_allclose(R_world_body(0, 0, math.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # nose up: body forward gains an upward (negative down) component
    assert (R_world_body(0, 0.3, 0) @ [1, 0, 0])[2] < 0


def test_thesis_z_up_arms_hang_below_the_hull() -> None:
    np.testing.assert_allclose(flu_to_frd([0.03936, 0.0, -0.81836]), [0.03936, 0.0, 0.81836])
    np.testing.assert_allclose(flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(-100, 100))
def test_geodetic_round_trip(n: float, e: float, d: float) -> None:
    lat, lon, alt = ned_to_geodetic(n, e, d, 47.397742, 8.545594, 488.0)
    back = geodetic_to_ned(lat, lon, alt, 47.397742, 8.545594, 488.0)
    np.testing.assert_allclose(back, (n, e, d), atol=1e-6)
