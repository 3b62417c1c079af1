"""Property tests of pipeline.geometry against pyquaternion / nuscenes-devkit conventions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from nuscenes.eval.common.utils import quaternion_yaw
from nuscenes.utils.geometry_utils import transform_matrix
from pyquaternion import Quaternion

from pipeline import geometry as geo
from pipeline.configs import HERMES_ROI, PAPER_ROI

FINITE = st.floats(-1.0, 1.0, allow_nan=False)
quats = st.tuples(FINITE, FINITE, FINITE, FINITE).filter(lambda q: np.linalg.norm(q) > 0.1).map(
    lambda q: np.asarray(q) / np.linalg.norm(q))
trans = arrays(np.float64, 3, elements=st.floats(-500, 500, allow_nan=False))
pts = arrays(np.float64, (7, 3), elements=st.floats(-100, 100, allow_nan=False))
FAST = settings(max_examples=60, deadline=None)


def angle_diff(a: float, b: float) -> float:
    """|a - b| modulo 2 pi, in [0, pi]."""
    return float(abs(np.angle(np.exp(1j * (a - b)))))


@st.composite
def rigid(draw) -> np.ndarray:
    return geo.transform_from_pose(draw(trans), draw(quats))


@FAST
@given(quats)
def test_rotation_matches_pyquaternion_and_round_trips(q):
    r = geo.rotation_from_quaternion(q)
    np.testing.assert_allclose(r, Quaternion(q).rotation_matrix, atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    back = geo.quaternion_from_rotation(r)
    assert back[0] >= 0
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-6     # q and -q are one rotation


@FAST
@given(trans, quats)
def test_transform_from_pose_matches_devkit(t, q):
    np.testing.assert_allclose(geo.transform_from_pose(t, q), transform_matrix(t, Quaternion(q)), atol=1e-9)
    np.testing.assert_allclose(geo.invert(geo.transform_from_pose(t, q)),
                               transform_matrix(t, Quaternion(q), inverse=True), atol=1e-9)
    t2, q2 = geo.pose_from_transform(geo.transform_from_pose(t, q))
    np.testing.assert_allclose(geo.transform_from_pose(t2, q2), geo.transform_from_pose(t, q), atol=1e-9)


@FAST
@given(rigid(), rigid(), rigid(), pts)
def test_inverse_and_composition(a, b, c, p):
    np.testing.assert_allclose(geo.invert(a) @ a, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(geo.compose(a, b, c), a @ b @ c, atol=1e-9)
    np.testing.assert_allclose(geo.apply(geo.compose(a, b), p), geo.apply(a, geo.apply(b, p)), atol=1e-8)
    np.testing.assert_allclose(geo.apply(geo.invert(a), geo.apply(a, p)), p, atol=1e-8)
    # a_from_b through global: p_b -> global -> a
    np.testing.assert_allclose(geo.a_from_b_via_global(a, b), np.linalg.inv(a) @ b, atol=1e-8)


@FAST
@given(quats.filter(lambda q: np.hypot(*Quaternion(q).rotation_matrix[:2, 0]) > 0.1))   # yaw defined
def test_yaw_conventions_match_devkit(q):
    yaw = geo.yaw_from_quaternion(q)
    assert angle_diff(yaw, quaternion_yaw(Quaternion(q))) < 1e-9
    deg = geo.yaw_degrees_0_360(q)
    assert 0.0 <= deg <= 360.0          # BEVFormer: deg + 360 for deg < 0 (360.0 only for deg ~ -0)
    assert angle_diff(np.deg2rad(deg), yaw) < 1e-9


@FAST
@given(st.floats(-3.1, 3.1))
def test_yaw_rotation_round_trip(yaw):
    r = geo.rotation_from_yaw(yaw)
    assert geo.yaw_from_rotation(r) == pytest.approx(yaw, abs=1e-12)
    q = geo.quaternion_from_rotation(r)
    np.testing.assert_allclose(q, [np.cos(yaw / 2) * np.sign(np.cos(yaw / 2)), 0, 0,
                                   np.sin(yaw / 2) * np.sign(np.cos(yaw / 2))], atol=1e-9)


@FAST
@given(arrays(np.float32, (50, 3), elements=st.floats(-100, 100, width=32)))
def test_rays_recover_points(p):
    origin, d, depth = geo.rays_from_points(p)
    assert origin.tolist() == [0.0, 0.0, 0.0]
    nz = depth > 0
    np.testing.assert_allclose(np.linalg.norm(d[nz], axis=1), 1.0, atol=1e-12)
    assert np.abs(geo.points_from_rays(origin, d, depth) - p).max() <= 1e-4


def test_roi_is_strict_and_ego_box_inclusive():
    p = np.array([[51.2, 0, 0], [51.19, 0, 0], [0, -51.2, 0], [10, 10, -5.0], [10, 10, 2.99], [10, 10, 3.0]])
    assert geo.roi_mask(p, HERMES_ROI).tolist() == [False, True, False, False, True, False]
    assert geo.roi_mask(p, HERMES_ROI, strict=False).tolist() == [True, True, True, True, True, True]
    assert geo.roi_mask(np.array([[0, 10, 4.0], [0, 10, -4.0]]), PAPER_ROI).tolist() == [True, False]
    box = (-0.8, -1.5, 0.8, 2.5)
    e = np.array([[0.8, 2.5, 99.0], [-0.8, -1.5, -99.0], [0.81, 0, 0], [0, 2.51, 0], [0, -1.51, 0]])
    assert geo.ego_mask(e, box).tolist() == [True, True, False, False, False]
    keep = geo.target_mask(np.array([[0, 0, 0], [5, 5, 0], [40, 40, 0]]), HERMES_ROI, box, max_range=30.0)
    assert keep.tolist() == [False, True, False]


def test_command_rule():
    w = np.zeros((6, 3))
    mask = np.ones(6, dtype=bool)
    for y, cmd in ((2.0, 0), (5.0, 0), (-2.0, 1), (1.99, 2), (-1.99, 2)):
        w[-1, 1] = y
        assert geo.command_from_waypoints(w, mask, 2.0) == cmd
    w[:, 1] = [0, 0, 3.0, 0, 0, -9.0]
    mask[3:] = False                                   # the last VALID waypoint decides
    assert geo.command_from_waypoints(w, mask, 2.0) == 0
    assert geo.command_from_waypoints(w, np.zeros(6, dtype=bool), 2.0) == 2


@FAST
@given(rigid(), rigid(), rigid(), rigid(), pts)
def test_cam_from_lidar_composes_through_global(ge_l, e_l, ge_c, e_c, p):
    l2c = geo.cam_from_lidar(ge_l, e_l, ge_c, e_c)
    # a point in LiDAR coords -> global, then global -> camera
    world = geo.apply(ge_l @ e_l, p)
    np.testing.assert_allclose(geo.apply(l2c, p), geo.apply(np.linalg.inv(ge_c @ e_c), world), atol=1e-6)
    k = np.array([[1000.0, 0, 800], [0, 1000, 450], [0, 0, 1]])
    l2i = geo.img_from_lidar(k, l2c)
    np.testing.assert_allclose(l2i[:3, :3], k @ l2c[:3, :3], atol=1e-9)
    np.testing.assert_allclose(l2i[3], [0, 0, 0, 1])


@FAST
@given(rigid(), st.floats(-3.1, 3.1), st.floats(-20, 20), st.floats(-20, 20))
def test_xy_yaw_in_frame(g0, dyaw, dx, dy):
    step = geo.transform_from_pose([dx, dy, 0.0], [np.cos(dyaw / 2), 0, 0, np.sin(dyaw / 2)])
    out = geo.xy_yaw_in_frame(geo.invert(g0), [g0 @ step])
    np.testing.assert_allclose(out[0, :2], [dx, dy], atol=1e-8)
    assert np.cos(out[0, 2] - dyaw) == pytest.approx(1.0, abs=1e-9)
