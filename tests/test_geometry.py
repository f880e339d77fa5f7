"""The shared geometry against independent computations: world ↔ camera transforms (explicit matrix
algebra), back-projection and projection (round trip, distortion included), pixel rays of a pinhole,
the inverse-depth sampler (exact on a plane, computed analytically), and the one visibility test on a
hand-built scene (a wall in front of a point, a point in front of it, one outside the field of view)."""

import numpy as np
import pytest

from refpose.cameras import COLMAP_FROM_OPENCV, backproject, make_camera, pinhole_rays, pixel_rays, project, sample_inverse_depth
from refpose.poses import Pose, camera_center, directions_to_world, to_camera, to_world
from refpose.visibility import OCCLUSION_EPS, views_seeing, window_camera


def _pose():
    return Pose.look_at([1.0, -2.0, 1.5], [6.0, 3.0, 0.5])


def test_world_camera_transforms_are_the_matrix_algebra():
    pose = _pose()
    R, t = pose.R, pose.t
    X = np.random.default_rng(0).normal(size=(50, 3)) * 10
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    Xh = np.c_[X, np.ones(len(X))]
    Xc = (T @ Xh.T).T[:, :3]
    np.testing.assert_allclose(to_camera(X, R, t), Xc, atol=1e-12)
    np.testing.assert_allclose(pose.transform(X), Xc, atol=1e-12)
    back = (np.linalg.inv(T) @ np.c_[Xc, np.ones(len(X))].T).T[:, :3]
    np.testing.assert_allclose(to_world(Xc, R, t), back, atol=1e-12)
    np.testing.assert_allclose(pose.to_world(Xc), X, atol=1e-12)
    # the centre maps to the camera origin; directions rotate without the translation
    c = camera_center(R, t)
    np.testing.assert_allclose(c, [1.0, -2.0, 1.5], atol=1e-12)
    np.testing.assert_allclose(pose.center, c)
    np.testing.assert_allclose(to_camera(c[None], R, t), 0, atol=1e-12)
    d = np.array([[0, 0, 1.0], [1, 0, 0]])
    np.testing.assert_allclose(directions_to_world(d, R), (R.T @ d.T).T, atol=1e-12)
    fwd = np.array([5.0, 5.0, -1.0]) / np.linalg.norm([5.0, 5.0, -1.0])
    np.testing.assert_allclose(directions_to_world(d, R)[0], fwd, atol=1e-12)  # the optical axis looks at the target


@pytest.mark.parametrize(
    "model,params",
    [
        ("PINHOLE", [300, 310, 160.3, 119.7]),
        ("SIMPLE_RADIAL", [350, 200, 150, -0.05]),
        ("OPENCV", [320, 330, 161, 118, -0.1, 0.02, 0.001, -0.002]),
    ],
)
def test_project_of_backproject_is_the_pixel(model, params):
    cam = make_camera(model, 320, 240, params)
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [320, 240], (400, 2))
    z = rng.uniform(0.5, 80, 400)
    X = backproject(cam, uv, z)
    np.testing.assert_allclose(X[:, 2], z, rtol=1e-12)  # z-depth, not distance along the ray
    np.testing.assert_allclose(project(cam, X), uv, atol=1e-6)
    np.testing.assert_allclose(pixel_rays(cam, uv)[:, 2], 1.0)


def test_pinhole_rays_invert_K():
    K = np.array([[300.0, 0, 160.3], [0, 310.0, 119.7], [0, 0, 1]])
    uv = np.random.default_rng(2).uniform(0, 300, (7, 5, 2))
    r = pinhole_rays(K, uv)
    assert r.shape == (7, 5, 3)
    np.testing.assert_allclose(r, np.c_[uv.reshape(-1, 2), np.ones(35)].dot(np.linalg.inv(K).T).reshape(7, 5, 3), atol=1e-12)
    cam = make_camera("PINHOLE", 320, 240, [300, 310, 160.3, 119.7])
    np.testing.assert_allclose(r.reshape(-1, 3), pixel_rays(cam, uv.reshape(-1, 2)), atol=1e-12)


def _plane_depth(K, n, d, w, h):
    """z-depth at every pixel centre of the plane n·X = d (camera frame), per ray, analytically."""
    u, v = np.meshgrid(np.arange(w) + COLMAP_FROM_OPENCV, np.arange(h) + COLMAP_FROM_OPENCV)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return d / (rays @ n)


def test_inverse_depth_sampling_is_exact_on_a_plane():
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    n = np.array([0.5, -0.3, 1.0])
    n /= np.linalg.norm(n)
    depth = _plane_depth(K, n, 7.0, 160, 120)  # float64: exact up to rounding
    xy = np.random.default_rng(3).uniform([0, 0], [159, 119], (2000, 2))  # OpenCV positions, inside
    z, block, inside = sample_inverse_depth(depth, xy)
    assert inside.all() and block.shape == (4, 2000)
    # the plane's depth on each position's ray, analytically (COLMAP position = OpenCV + 0.5)
    uv = xy + COLMAP_FROM_OPENCV
    r = np.c_[(uv - K[:2, 2]) / np.diag(K)[:2], np.ones(len(uv))]
    np.testing.assert_allclose(z, 7.0 / (r @ n), rtol=1e-12)
    # interpolating depth (not its inverse) would be off by far more
    x0, y0 = np.floor(xy).astype(int).T
    fx, fy = (xy - np.floor(xy)).T
    lin = (
        depth[y0, x0] * (1 - fx) * (1 - fy)
        + depth[y0, x0 + 1] * fx * (1 - fy)
        + depth[y0 + 1, x0] * (1 - fx) * fy
        + depth[y0 + 1, x0 + 1] * fx * fy
    )
    assert np.abs(lin - 7.0 / (r @ n)).max() > 1e3 * np.abs(z - 7.0 / (r @ n)).max()


def test_inverse_depth_sampling_blocks_borders_and_holes():
    depth = np.arange(1, 13, dtype=np.float32).reshape(3, 4)  # 3 rows, 4 columns
    depth[2, 3] = np.nan
    xy = np.array([[0.0, 0.0], [1.5, 0.5], [2.5, 1.5], [-0.3, 0.0], [3.0, 0.0], [np.nan, 1.0], [1.0, 1.0]])
    z, block, inside = sample_inverse_depth(depth, xy)
    assert inside.tolist() == [True, True, True, False, False, False, True]
    assert z[0] == 1.0 and block[:, 0].tolist() == [1, 2, 5, 6]  # a pixel centre: that pixel's depth
    assert z[1] == pytest.approx(1 / np.mean(1 / np.array([2, 3, 6, 7.0])))  # the block's centre
    assert np.isnan(z[2]) and np.isnan(z[5])  # a block pixel without depth; no position
    assert z[3] == 1.0 and z[4] == 4.0  # beyond the border pixel centres: clamped to the edge
    assert z[6] == 6.0
    z0, _, _ = sample_inverse_depth(np.where(depth > 5, depth, 0), [[0.5, 0.5], [1.0, 1.0]])  # 0: no surface
    assert np.isnan(z0[0]) and z0[1] == 6.0


def test_inverse_depth_sampler_reused_on_other_maps():
    """A sampler built once (the renderer keeps one per camera) gives each new map what a fresh sampling
    of it gives, and the analytic depths of two different planes; a map of another size is refused."""
    from refpose.cameras import _CHUNK, InverseDepthSampler

    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    xy = np.random.default_rng(4).uniform([-2, -2], [161, 121], (_CHUNK + 500, 2))  # two chunks, some outside
    xy[7] = np.nan
    sampler = InverseDepthSampler((120, 160), xy)
    uv = xy + COLMAP_FROM_OPENCV
    r = np.c_[(uv - K[:2, 2]) / np.diag(K)[:2], np.ones(len(uv))]
    for n, d in (([0.5, -0.3, 1.0], 7.0), ([-0.2, 0.4, 1.0], 3.0)):
        n = np.asarray(n) / np.linalg.norm(n)
        depth = _plane_depth(K, n, d, 160, 120)
        z, block, inside = sampler(depth)
        fresh = sample_inverse_depth(depth, xy)
        for a, b in zip((z, block, inside), fresh):
            assert np.array_equal(a, b, equal_nan=True)
        assert np.isnan(z[7]) and not inside[7]
        np.testing.assert_allclose(z[inside], (d / (r @ n))[inside], rtol=1e-12)
    with pytest.raises(ValueError, match="this sampler is for"):
        sampler(np.ones((121, 160)))
    # the inverse depths of the blocks (what the renderer's planarity test uses): NaN where a pixel has none
    depth = _plane_depth(K, np.array([0.0, 0.0, 1.0]), 5.0, 160, 120)
    depth[50:60, 70:90] = np.nan
    z, block, inside = sampler(depth)
    zi, inv, inside_i = sampler.inverse(depth)
    assert np.array_equal(z, zi, equal_nan=True) and np.array_equal(inside, inside_i)
    has = np.isfinite(block)
    assert not has.all() and np.array_equal(inv[has], 1.0 / block[has]) and np.isnan(inv[~has]).all()


# --- visibility -----------------------------------------------------------------------------------


def _scene(triangles):
    import open3d as o3d

    V = np.asarray(triangles, np.float32).reshape(-1, 3)
    F = np.arange(len(V), dtype=np.uint32).reshape(-1, 3)
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(V), o3d.core.Tensor(F))
    return sc


def _quad(x, y0, y1, z0, z1):
    """Two triangles of the plane x = const, y in [y0, y1], z in [z0, z1]."""
    a, b, c, d = [x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]
    return [a, b, c, a, c, d]


def test_visibility_wall_front_and_field_of_view():
    # a camera at the origin looking along +x; a wall at x = 5 (y, z in [-1, 1]) and a back wall at x = 10
    cam = make_camera("PINHOLE", 200, 200, [100, 100, 100, 100])  # ±45° field of view
    pose = Pose.look_at([0, 0, 0], [1, 0, 0])
    sc = _scene(_quad(5, -1, 1, -1, 1) + _quad(10, -20, 20, -20, 20))
    n = np.tile([-1.0, 0, 0], (4, 1))
    P = np.array(
        [
            [10, 0.3, 0.2],  # on the back wall, behind the front wall: occluded
            [5, 0.5, -0.4],  # on the front wall: seen
            [10, 5.0, 0.0],  # on the back wall, beside the front wall, in view: seen
            [10, 0.0, 12.0],
        ]
    )  # on the back wall, 50° above the axis: outside the field of view
    assert views_seeing(P, n, [(cam, pose)], sc).tolist() == [0, 1, 1, 0]
    # a second camera 4 m to the side sees the first point past the front wall's edge; distance and
    # incidence limits (from it: P[0] 10.7 m, 20°; P[1] 6.1 m, 35°; P[2] 10.0 m, 6°)
    pose2 = Pose.look_at([0, 4, 0], [10, 4, 0])
    both = [(cam, pose), (cam, pose2)]
    assert views_seeing(P, n, both, sc).tolist() == [1, 2, 2, 0]
    assert views_seeing(P, n, both, sc, max_dist=8.0).tolist() == [0, 2, 0, 0]
    assert views_seeing(P, n, both, sc, max_incidence_deg=30.0).tolist() == [1, 1, 2, 0]
    # behind the camera, or nearer than min_depth: not seen
    assert views_seeing(P[1:2], n[:1], [(cam, Pose.look_at([0, 0, 0], [-1, 0, 0]))], sc).tolist() == [0]
    assert views_seeing(P[1:2], n[:1], [(cam, pose)], sc, min_depth=6.0).tolist() == [0]


def test_visibility_occlusion_epsilon_and_window_camera():
    cam = make_camera("PINHOLE", 200, 200, [100, 100, 100, 100])
    pose = Pose.look_at([0, 0, 0], [1, 0, 0])
    sc = _scene(_quad(5, -1, 1, -1, 1))
    n = np.array([[-1.0, 0, 0]])
    # a point just behind the wall counts as seen within OCCLUSION_EPS, not beyond it
    assert views_seeing([[5 + 0.5 * OCCLUSION_EPS, 0.1, 0.1]], n, [(cam, pose)], sc).tolist() == [1]
    assert views_seeing([[5 + 2 * OCCLUSION_EPS, 0.1, 0.1]], n, [(cam, pose)], sc).tolist() == [0]
    # the window camera's image is the window of normalised coordinates it is made for
    win = window_camera(0.55, 0.4)
    pts = np.array([[5, 0.54 * 5, 0], [5, 0.56 * 5, 0], [5, 0, 0.39 * 5], [5, 0, 0.41 * 5]])
    sc_far = _scene(_quad(50, -100, 100, -100, 100))
    assert views_seeing(pts, np.tile(n, (4, 1)), [(win, pose)], sc_far).tolist() == [1, 0, 1, 0]
