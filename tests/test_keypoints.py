"""Keypoint adjustment (refpose.sfm.keypoints) against warps known in closed form: the adjusted
observations must land where the reference keypoint's surface point truly is in the other image."""

import cv2
import numpy as np
import pytest

from refpose.sfm.keypoints import (
    ADJUSTED,
    FLAT_REFERENCE,
    MOVED_TOO_FAR,
    OUTSIDE_IMAGE,
    POOR_MATCH,
    REFERENCE,
    adjust_observations,
)

H, W = 240, 320


def texture(seed, h=H, w=W):
    rng = np.random.default_rng(seed)
    g = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 2.0)
    return (g - g.min()) / (g.max() - g.min())


def colmap_affine(A, b):
    """The map of COLMAP pixel coordinates (pixel centres at +0.5) that cv2.warpAffine(src, [A | b])
    applies to the image content (cv2 puts pixel centres at integers): q = A (p - 0.5) + b + 0.5."""
    return lambda p: (np.asarray(p) - 0.5) @ np.asarray(A).T + b + 0.5


def inverse_affine(f):
    o = f(np.zeros(2))
    A_inv = np.linalg.inv(np.column_stack([f([1.0, 0.0]) - o, f([0.0, 1.0]) - o]))
    return lambda q: (np.asarray(q) - o) @ A_inv.T


def frame(scale):
    return np.eye(2) * scale


@pytest.fixture(scope="module")
def warped():
    src = texture(0)
    th = np.radians(6.0)
    A = np.array([[1.08, 0.06], [-0.04, 0.95]]) @ np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    b = np.array([12.0, -7.0])
    dst = cv2.warpAffine(src, np.hstack([A, b[:, None]]), (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return src, dst, colmap_affine(A, b)


def test_observations_move_onto_the_reference_point(warped):
    src, dst, to_dst = warped
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(60, W - 60, 40), rng.uniform(60, H - 60, 40)])
    q = to_dst(p)
    start = q + rng.uniform(-0.7, 0.7, q.shape)  # SIFT's scatter, and more
    n = len(p)
    track = np.repeat(np.arange(n), 2)
    image = np.tile([0, 1], n)
    xy = np.empty((2 * n, 2))
    xy[0::2], xy[1::2] = p, start
    # image 0's keypoints have the larger scale: the median of two is the second, so they are the references;
    # the warps start from the SIFT frames' similarity (here the identity), not from the true affine map
    frames = np.array([frame(3.2), frame(3.0)] * n)
    images = {0: cv2.GaussianBlur(src, (0, 0), 1.0), 1: cv2.GaussianBlur(dst, (0, 0), 1.0)}
    new, status = adjust_observations(track, image, xy, frames, images.__getitem__)
    assert (status[0::2] == REFERENCE).all() and (new[0::2] == p).all()
    assert (status[1::2] == ADJUSTED).all()
    before = np.linalg.norm(start - q, axis=1)
    after = np.linalg.norm(new[1::2] - q, axis=1)
    assert np.median(before) > 0.3
    assert np.median(after) < 0.02 and after.max() < 0.06, after


def test_the_median_scale_observation_is_the_reference(warped):
    src, dst, to_dst = warped
    p = np.array([[150.0, 120.0]])
    q = to_dst(p)
    xy = np.vstack([q + 0.4, p, q - 0.3])
    frames = np.array([frame(2.0), frame(3.0), frame(5.0)])  # image 1 (p) has the median scale
    images = {0: dst, 1: src, 2: dst}
    new, status = adjust_observations([7, 7, 7], [0, 1, 2], xy, frames, images.__getitem__)
    assert list(status) == [ADJUSTED, REFERENCE, ADJUSTED]
    assert np.linalg.norm(new[[0, 2]] - q, axis=1).max() < 0.06


def test_bad_matches_keep_their_sift_positions(warped):
    src, dst, to_dst = warped
    to_src = inverse_affine(to_dst)
    flat = src.copy()
    flat[:, :100] = 0.5  # a blank wall on the left
    other = texture(5)  # a different surface altogether
    p = np.array([[50.0, 120.0], [200.0, 120.0], [200.0, 120.0], [0.0, 0.0]])
    p[3] = to_src(np.array([W - 4.0, 120.0]))  # a point 4 px from image 1's right border: its patch leaves the image
    q = to_dst(p)
    xy = np.empty((8, 2))
    xy[0::2], xy[1::2] = p, q + 0.3
    frames = np.array([frame(3.2), frame(3.0)] * 4)
    track = np.repeat(np.arange(4), 2)
    # image 1: the warped texture; image 2: an unrelated one (track 2 is a mismatch)
    image = np.array([0, 1, 0, 1, 0, 2, 0, 1])
    images = {0: flat, 1: dst, 2: other}
    new, status = adjust_observations(track, image, xy, frames, images.__getitem__)
    assert status[1] == FLAT_REFERENCE
    assert status[3] == ADJUSTED
    assert status[5] in (POOR_MATCH, MOVED_TOO_FAR)
    assert status[7] == OUTSIDE_IMAGE
    kept = [1, 5, 7]
    assert (new[kept] == xy[kept]).all()
    assert np.linalg.norm(new[3] - q[1]) < 0.06


def test_the_result_does_not_depend_on_the_threads(warped):
    """Tracks over four images, each image's rows worked on in its own thread: the same moves and statuses
    on 1 and 3 threads, and each thread reads only its image (the loads are counted)."""
    src, dst, to_dst = warped
    rng = np.random.default_rng(2)
    n = 60
    p = np.column_stack([rng.uniform(40, W - 40, n), rng.uniform(40, H - 40, n)])
    q = to_dst(p)
    track = np.repeat(np.arange(n), 4)
    image = np.tile([0, 1, 2, 3], n)
    xy = np.empty((4 * n, 2))
    xy[0::4], xy[1::4], xy[2::4], xy[3::4] = p, q + 0.4, q - 0.3, p + rng.uniform(-0.5, 0.5, p.shape)
    frames = np.array([frame(s) for s in rng.uniform(2.8, 3.4, 4 * n)])  # the references in every image
    images = {0: src, 1: dst, 2: dst, 3: src}
    out = {}
    for threads in (1, 3):
        loads = []
        out[threads] = adjust_observations(track, image, xy, frames, lambda i: loads.append(i) or images[i], threads=threads)
        assert sorted(loads) == [0, 0, 1, 1, 2, 2, 3, 3]  # each image twice: its references, its warps
    assert (out[1][1] == out[3][1]).all() and (out[1][1] == ADJUSTED).sum() > n
    assert np.array_equal(out[1][0], out[3][0])


def _scene(seed=0, n_points=300, outlier_fraction=0.06):
    """Five cameras around a cloud of points; observations are the true projections plus 0.2 px of noise,
    a few of them 8 px off (mismatches). Returns (reconstruction at the true poses, true centres)."""
    import pycolmap

    from refpose.poses import Pose

    rng = np.random.default_rng(seed)
    X = rng.uniform([-3, -2, 8], [3, 2, 14], (n_points, 3))
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=800, height=600, params=[700, 400, 300], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    poses = [Pose.look_at(np.array([x, -1.0, 0.0]), np.array([0, 0, 11.0]), up=(0, -1, 0)) for x in (-4, -2, 0, 2, 4)]
    tracks = [[] for _ in range(n_points)]
    for i, pose in enumerate(poses, 1):
        uv = cam.img_from_cam((X @ pose.R.T) + pose.t)
        uv = uv + rng.normal(0, 0.2, uv.shape)
        bad = rng.random(n_points) < outlier_fraction
        uv[bad] += rng.choice([-8.0, 8.0], (bad.sum(), 2))
        img = pycolmap.Image(name=f"{i}.jpg", camera_id=1, image_id=i)
        img.points2D = pycolmap.Point2DList([pycolmap.Point2D(xy) for xy in uv])
        rec.add_image_with_trivial_frame(img, pose.to_rigid3d())
        for k in range(n_points):
            tracks[k].append((i, k))
    for k, x in enumerate(X):
        track = pycolmap.Track()
        for i, j in tracks[k]:
            track.add_element(i, j)
        rec.add_point3D(x, track)
    return rec, {f"{i}.jpg": p.center for i, p in enumerate(poses, 1)}


@pytest.mark.parametrize("cauchy_px", [0.0, 0.5])
def test_final_bundle_adjustment_holds_constant_frames_and_resists_outliers(cauchy_px):
    from refpose.poses import Pose, image_pose
    from refpose.sfm.keypoints import bundle_adjustment

    rec, centres = _scene()
    rng = np.random.default_rng(3)
    fixed = {}
    for iid, im in rec.images.items():
        pose = image_pose(im)
        if iid in (1, 5):  # the base frames: held
            fixed[iid] = np.asarray(im.cam_from_world().params).copy()
            continue
        moved = Pose.from_center(pose.R, pose.center + rng.normal(0, 0.05, 3))
        rec.frames[im.frame_id].rig_from_world = moved.to_rigid3d()
    report = bundle_adjustment(rec, cauchy_px, False, 1, constant_frames=[rec.images[i].frame_id for i in (1, 5)])
    for iid, params in fixed.items():
        assert (np.asarray(rec.images[iid].cam_from_world().params) == params).all()
    err = max(np.linalg.norm(image_pose(rec.images[i]).center - centres[f"{i}.jpg"]) for i in (2, 3, 4))
    assert report["loss"] == ("cauchy" if cauchy_px else "squared")
    if cauchy_px:
        assert err < 0.004, err  # mismatches 8 px off barely count
    else:
        assert 0.004 < err < 0.05, err  # least squares: they pull the free cameras by centimetres
