"""Planar fill of the fused cloud (refpose.mvs.planes) on scenes built in closed form: a wall whose
middle has no fused points is filled on the wall's true plane, and a real opening in a wall, through which
the views see a surface behind, is not."""

import numpy as np

from refpose.mvs.conf import PlaneConf
from refpose.mvs.planes import detect_planes, fill_planes
from refpose.mvs.workspace import View
from refpose.poses import Pose

CELL = 0.05
CONF = PlaneConf(plane_min_points=500, plane_close_m=0.5)


def _view(name, center, target, f=300.0, w=320, h=240):
    p = Pose.look_at(center, target, up=(0.0, 0.0, 1.0))
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    return View(name, K, p.R, p.t, w, h)


def _wall(y, x0, x1, z0, z1, tilt=0.0, step=CELL, keep=lambda x, z: np.ones_like(x, bool)):
    """Points (and normals, towards -y) of the wall y = y0 + tilt·x between x0..x1, z0..z1 where ``keep``."""
    x, z = np.meshgrid(np.arange(x0, x1, step), np.arange(z0, z1, step))
    x, z = x.ravel(), z.ravel()
    k = keep(x, z)
    P = np.stack([x[k], y + tilt * x[k], z[k]], 1)
    n = np.array([-tilt, 1.0, 0.0]) / np.hypot(1.0, tilt)
    return P, np.repeat(-n[None], len(P), 0)


def _outside_the_hole(x, z):
    return ~((np.abs(x) < 1.5) & (np.abs(z - 2.0) < 0.75))


def _wall_depth(v, y=0.0, h=240, w=320):
    """The z-depth map of the plane y = ``y`` seen by view ``v`` (what stereo finds on a weak wall, roughly)."""
    xs, ys = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([xs, ys, np.ones_like(xs)], -1) @ np.linalg.inv(v.K).T  # camera frame, z = 1
    dirs = rays @ v.R  # world frame
    z = (y - v.center[1]) / dirs[..., 1]
    return np.where(z > 0, z, np.nan)


def _views():
    # four cameras 6 m in front of the wall (y = 0), looking at it from the street (y = -6)
    return {f"v{i}": _view(f"v{i}", [x, -6.0, 1.6], [x * 0.5, 0.0, 2.0]) for i, x in enumerate((-3.0, -1.0, 1.0, 3.0))}


def test_a_tilted_wall_is_detected_on_its_own_plane():
    """The wall is tilted 1.5° from the given orientation (y): its plane is refitted from its points."""
    tilt = np.tan(np.radians(1.5))
    P, N = _wall(0.0, -5, 5, 0, 4, tilt=tilt)
    planes = detect_planes(P, N, np.array([[0.0, 1.0, 0.0]]), CONF)
    assert len(planes) == 1
    n, d, idx = planes[0]
    true_n = np.array([-tilt, 1.0, 0.0]) / np.hypot(1.0, tilt)
    assert abs(abs(n @ true_n) - 1) < 1e-6 and len(idx) == len(P)
    assert np.abs(P @ n + d).max() < 1e-6


def test_the_hole_of_a_wall_is_filled_on_its_plane():
    """A 3 m × 1.5 m hole in the middle of a wall (a weakly textured patch: no fused points) and the street;
    the views see the hole with nothing behind it: filled, every added point on the wall's plane and in the
    hole."""
    Pw, Nw = _wall(0.0, -5, 5, 0, 4, keep=_outside_the_hole)
    views = _views()
    depth = {n: _wall_depth(v) for n, v in views.items()}  # the views' own maps have the wall's depth
    X, Nx, Cx, report = fill_planes(Pw, Nw, np.full((len(Pw), 3), 0.5), views, depth, np.array([[0.0, 1.0, 0.0]]), CONF, CELL)
    inside = (np.abs(X[:, 0]) < 1.5 + CELL) & (np.abs(X[:, 2] - 2.0) < 0.75 + CELL)
    assert np.abs(X[:, 1]).max() < 1e-6 and inside.all()
    assert len(X) > 0.8 * (3.0 / CELL - 2) * (1.5 / CELL - 2)  # the hole, less the one-cell margin by its points
    assert np.allclose(Nx, [0.0, -1.0, 0.0]) and np.allclose(Cx, 0.5)  # normals as the wall's points, colour of the nearest
    assert report["added_points"] == len(X) and report["planes"][0]["added"] == len(X)


def test_an_opening_that_the_views_see_through_is_not_filled():
    """The same hole is a doorway: the views see a wall 3 m behind it (y = 3) through it. Every candidate
    in the opening is seen through, so nothing is added there."""
    Pw, Nw = _wall(0.0, -5, 5, 0, 4, keep=_outside_the_hole)
    Pb, Nb = _wall(3.0, -4, 4, 0.5, 3.5, step=0.03)
    P, N = np.concatenate([Pw, Pb]), np.concatenate([Nw, Nb])
    views = _views()
    conf = PlaneConf(plane_min_points=500, plane_close_m=0.5, plane_max_facades=1)
    X, _, _, report = fill_planes(
        P,
        N,
        np.full((len(P), 3), 0.5),
        views,
        {n: np.full((240, 320), np.nan) for n in views},
        np.array([[0.0, 1.0, 0.0]]),
        conf,
        CELL,
    )
    in_opening = (np.abs(X[:, 1]) < 0.05) & (np.abs(X[:, 0]) < 1.4) & (np.abs(X[:, 2] - 2.0) < 0.65)
    assert not in_opening.any()
    assert len(report["planes"]) == 2  # both walls are planes; neither adds surface in the opening


def test_a_hole_without_depths_in_any_view_is_not_filled():
    """The hole of the first test, but no view's depth map has a depth there (the empty space between two
    buildings whose facades line up, with the sky behind): no view sees through it, yet nothing supports
    a surface there, so nothing is added in the hole."""
    Pw, Nw = _wall(0.0, -5, 5, 0, 4, keep=_outside_the_hole)
    views = _views()
    depth = {n: _wall_depth(v) for n, v in views.items()}
    for n, v in views.items():  # blank the hole in each view's map: the hole's corners projected, a box
        corners = np.array([[x, 0.0, z] for x in (-1.5, 1.5) for z in (1.25, 2.75)])
        uv = (corners @ v.R.T + v.t) @ v.K.T
        uv = uv[:, :2] / uv[:, 2:]
        x0, y0 = np.floor(uv.min(0)).astype(int) - 1
        x1, y1 = np.ceil(uv.max(0)).astype(int) + 1
        depth[n][max(0, y0) : y1, max(0, x0) : x1] = np.nan
    X, _, _, report = fill_planes(Pw, Nw, np.full((len(Pw), 3), 0.5), views, depth, np.array([[0.0, 1.0, 0.0]]), CONF, CELL)
    in_hole = (np.abs(X[:, 0]) < 1.4) & (np.abs(X[:, 2] - 2.0) < 0.65)
    assert not in_hole.any()


def test_the_fusion_step_adds_the_fill_to_the_cloud():
    """run_fusion's step (refpose.mvs.pipeline._fill_planes): the orientations found from the cloud and the
    views (up, and the wall's normal), the hole filled, the cloud's own points kept first and unchanged."""
    import open3d as o3d

    from refpose.mvs.pipeline import _fill_planes

    Pw, Nw = _wall(0.0, -5, 5, 0, 4, keep=_outside_the_hole)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Pw))
    pcd.normals = o3d.utility.Vector3dVector(Nw)
    pcd.colors = o3d.utility.Vector3dVector(np.full((len(Pw), 3), 0.25))
    views = _views()
    depth = {n: _wall_depth(v) for n, v in views.items()}
    out, report = _fill_planes(pcd, views, depth, PlaneConf(plane_fill=True, plane_min_points=500, plane_close_m=0.5), CELL)
    P = np.asarray(out.points)
    assert np.array_equal(P[: len(Pw)], Pw) and len(P) == len(Pw) + report["added_points"] > len(Pw)
    assert np.abs(P[len(Pw) :, 1]).max() < 1e-6  # on the wall
    assert any(abs(d[1]) > 0.99 for d in report["directions"])  # the wall's normal among the orientations
    assert np.allclose(np.asarray(out.colors)[len(Pw) :], 0.25)


def _hole_box(v, pad=1):
    """The pixel box (x0, y0, x1, y1) of the hole of :func:`_outside_the_hole` in view ``v``."""
    corners = np.array([[x, 0.0, z] for x in (-1.5, 1.5) for z in (1.25, 2.75)])
    uv = (corners @ v.R.T + v.t) @ v.K.T
    uv = uv[:, :2] / uv[:, 2:]
    x0, y0 = np.floor(uv.min(0)).astype(int) - pad
    x1, y1 = np.ceil(uv.max(0)).astype(int) + pad
    return max(0, x0), max(0, y0), x1, y1


def test_texture_map_is_the_windowed_standard_deviation():
    """On a checkerboard of grey 0 and 1 (0 and 255 levels), the map inside the border equals NumPy's
    standard deviation of each 7 × 7 window, in grey levels (about 127); a flat image has none."""
    from refpose.mvs.planes import texture_map

    img = (np.indices((40, 40)).sum(0) % 2).astype(np.float32)
    tex = texture_map(img, window=7)
    ref = np.array([[img[y - 3 : y + 4, x - 3 : x + 4].std() * 255 for x in range(3, 37)] for y in range(3, 37)])
    np.testing.assert_allclose(tex[3:37, 3:37], ref, rtol=1e-4)
    assert np.abs(texture_map(np.full((20, 20), 0.4, np.float32))).max() < 1e-2


def test_the_texture_gate_fills_a_flat_hole_and_not_a_textured_one():
    """plane_max_texture: the hole of the first test, where the views' images are flat (a weak wall that
    stereo cannot match) is filled as without the gate; where they are textured (stereo could have found
    the depth there, and a hole means something else) nothing is added in the hole."""
    Pw, Nw = _wall(0.0, -5, 5, 0, 4, keep=_outside_the_hole)
    views = _views()
    depth = {n: _wall_depth(v) for n, v in views.items()}
    rng = np.random.default_rng(0)
    flat = {n: np.full((240, 320), 0.5, np.float32) for n in views}
    textured = {}
    for n, v in views.items():
        img = np.full((240, 320), 0.5, np.float32)
        x0, y0, x1, y1 = _hole_box(v, pad=4)
        img[y0:y1, x0:x1] = rng.uniform(0.2, 0.8, (y1 - y0, x1 - x0))  # texture over the hole in every view
        textured[n] = img
    conf = PlaneConf(plane_min_points=500, plane_close_m=0.5, plane_max_texture=2.0)
    args = (Pw, Nw, np.full((len(Pw), 3), 0.5), views, depth, np.array([[0.0, 1.0, 0.0]]))
    X_open, *_ = fill_planes(*args, CONF, CELL)
    X_flat, *_ = fill_planes(*args, conf, CELL, read_gray=flat.__getitem__)
    X_tex, *_ = fill_planes(*args, conf, CELL, read_gray=textured.__getitem__)
    assert len(X_open) > 0 and np.array_equal(X_flat, X_open)
    in_hole = (np.abs(X_tex[:, 0]) < 1.4) & (np.abs(X_tex[:, 2] - 2.0) < 0.65)
    assert not in_hole.any()


def test_colour_spread_is_the_robust_spread_of_the_views_chromaticity():
    """colour_spread against NumPy: three views that see a point, whose chromaticity maps are constant
    with known values; the fourth view is behind a confirmed depth (occluded) and does not count."""
    from refpose.mvs.planes import chromaticity_map, colour_spread

    views = _views()
    names = list(views)[:4]
    X = np.array([[0.0, 0.0, 2.0]])
    confirmed, chroma, values = {}, {}, [0.30, 0.34, 0.35]
    for j, n in enumerate(names):
        v = views[n]
        z = float((v.R @ X[0] + v.t)[2])
        confirmed[n] = np.full((240, 320), 0.5 * z if j == 3 else np.nan, np.float32)  # view 4: a surface in front
        rgb = np.zeros((240, 320, 3), np.float32)
        r = values[j] if j < 3 else 0.9
        rgb[..., 0], rgb[..., 1], rgb[..., 2] = 300 * r, 300 * 0.3, 300 * (0.7 - r)
        chroma[n] = chromaticity_map(rgb)
    got = colour_spread(X, {n: views[n] for n in names}, confirmed, chroma, tolerance=0.05)
    r = np.array(values)
    ref = 1.4826 * 255 * np.median(np.abs(r - np.median(r)))  # the r channel; g is the same in every view
    np.testing.assert_allclose(got, [ref], rtol=1e-3)
    lone = {n: confirmed[n] if n == names[0] else np.full((240, 320), 0.1, np.float32) for n in names}
    assert np.isnan(colour_spread(X, views, lone, chroma, 0.05))[0]  # one view sees it: no spread


def test_the_colour_gate_fills_a_hole_the_views_agree_on_and_not_one_they_do_not():
    """plane_max_colour_spread: the hole of the first test, where every view sees the same colour (one
    wall, whatever each view's exposure) is filled as without the gate; where each view sees another colour
    there (the sky, or what lies behind a gap) nothing is added in the hole."""
    Pw, Nw = _wall(0.0, -5, 5, 0, 4, keep=_outside_the_hole)
    views = _views()
    depth = {n: _wall_depth(v) for n, v in views.items()}
    wall = np.array([120.0, 100.0, 80.0])
    same, other = {}, {}
    for j, (n, v) in enumerate(views.items()):
        same[n] = np.broadcast_to(wall * (0.7 + 0.2 * j), (240, 320, 3)).copy()  # another exposure in each view
        img = np.broadcast_to(wall, (240, 320, 3)).copy()
        x0, y0, x1, y1 = _hole_box(v, pad=4)
        img[y0:y1, x0:x1] = [[90.0, 110.0, 130.0], [130.0, 100.0, 60.0], [70.0, 120.0, 100.0], [100.0, 90.0, 140.0]][j]
        other[n] = img
    conf = PlaneConf(plane_min_points=500, plane_close_m=0.5, plane_max_colour_spread=1.0)
    args = (Pw, Nw, np.full((len(Pw), 3), 0.5), views, depth, np.array([[0.0, 1.0, 0.0]]))
    X_open, *_ = fill_planes(*args, CONF, CELL)
    X_same, *_ = fill_planes(*args, conf, CELL, read_rgb=same.__getitem__)
    X_other, *_ = fill_planes(*args, conf, CELL, read_rgb=other.__getitem__)
    assert len(X_open) > 0 and np.array_equal(X_same, X_open)
    in_hole = (np.abs(X_other[:, 0]) < 1.4) & (np.abs(X_other[:, 2] - 2.0) < 0.65)
    assert not in_hole.any()
