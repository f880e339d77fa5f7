"""Pose algebra, checked against independent computations (scipy, pycolmap, quaternion algebra)."""

import numpy as np
import pycolmap
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from refpose.poses import (
    Pose,
    image_pose,
    perturb,
    pose_difference,
    quat_to_rotmat,
    reconstruction_poses,
    rotmat_to_quat,
    set_image_pose,
)

quats = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)
vecs = st.lists(st.floats(-100, 100, allow_nan=False), min_size=3, max_size=3)


@given(quats)
def test_quaternion_matches_scipy(q):
    q = np.array(q) / np.linalg.norm(q)
    R_scipy = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy: x, y, z, w
    np.testing.assert_allclose(quat_to_rotmat(q), R_scipy, atol=1e-9)
    q2 = rotmat_to_quat(R_scipy)
    assert abs(abs(np.dot(q2, q)) - 1) < 1e-9  # same rotation (q and -q)
    assert q2[0] >= 0


@given(quats, vecs, quats, vecs)
def test_pose_difference_independent(q1, t1, q2, t2):
    a, b = Pose(q1, t1), Pose(q2, t2)
    dpos, drot = pose_difference(a, b)
    # independent: DESIGN.md's trace formula on scipy's matrices, centres via 4x4 inverses
    Ra = Rotation.from_quat(np.r_[a.q[1:], a.q[0]]).as_matrix()
    Rb = Rotation.from_quat(np.r_[b.q[1:], b.q[0]]).as_matrix()
    angle = np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))
    ca = np.linalg.inv(a.matrix)[:3, 3]
    cb = np.linalg.inv(b.matrix)[:3, 3]
    assert drot == pytest.approx(angle, abs=2e-4)
    assert dpos == pytest.approx(np.linalg.norm(ca - cb), rel=1e-9, abs=1e-7)


@settings(max_examples=50)
@given(quats, vecs, st.floats(0, 5), st.floats(0, 20), st.integers(0, 2**31))
def test_perturb_exact_magnitudes(q, t, dpos, drot, seed):
    p = Pose(q, t)
    p2 = perturb(p, dpos, drot, np.random.default_rng(seed))
    e_pos, e_rot = pose_difference(p, p2)
    assert e_pos == pytest.approx(dpos, abs=1e-6)
    assert e_rot == pytest.approx(drot, abs=1e-4)


def test_look_at_and_centre():
    p = Pose.look_at([1, 2, 3], [1, 12, 3])
    np.testing.assert_allclose(p.center, [1, 2, 3], atol=1e-12)
    # the target is straight ahead (+z) and world up is image up (-y)
    np.testing.assert_allclose(p.transform([[1, 12, 3]])[0], [0, 0, 10], atol=1e-9)
    assert p.transform([[1, 2, 4]])[0][1] < 0


@given(quats, vecs)
def test_rigid3d_round_trip_and_projection_centre(q, t):
    p = Pose(q, t)
    r = p.to_rigid3d()
    np.testing.assert_allclose(np.asarray(r.matrix()), p.matrix[:3], atol=1e-9)
    back = Pose.from_rigid3d(r)
    assert pose_difference(p, back)[1] < 1e-6
    np.testing.assert_allclose(back.t, p.t, atol=1e-9)
    np.testing.assert_allclose(np.asarray(r.inverse().translation), p.center, atol=1e-7)


def test_reconstruction_image_poses():
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=100, height=100, params=[100, 50, 50], camera_id=1)
    rec.add_camera(cam)
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(cam.sensor_id)
    rec.add_rig(rig)
    truth = Pose.look_at([0, 0, 0], [0, 1, 0])
    frame = pycolmap.Frame(frame_id=1, rig_id=1, rig_from_world=Pose.identity().to_rigid3d())
    frame.add_data_id(pycolmap.data_t(cam.sensor_id, 1))
    rec.add_frame(frame)
    img = pycolmap.Image(name="a.jpg", camera_id=1, image_id=1, frame_id=1)
    rec.add_image(img)
    set_image_pose(rec, 1, truth)
    got = image_pose(rec.images[1])
    assert pose_difference(got, truth) == pytest.approx((0, 0), abs=1e-9)
    np.testing.assert_allclose(rec.images[1].projection_center(), truth.center, atol=1e-9)
    assert list(reconstruction_poses(rec)) == ["a.jpg"]
