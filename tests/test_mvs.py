"""Dense reconstruction: depth estimation against analytic geometry and real stereo ground truth,
consistency filtering, Poisson trimming, and the bad-input paths."""

import numpy as np
import pytest

from refpose.mvs import depth as dp
from refpose.mvs import fusion as fu
from refpose.mvs import stereo
from refpose.mvs.workspace import View
from refpose.poses import Pose


def _view(name, center, look_at, f=300.0, w=320, h=240):
    p = Pose.look_at(center, look_at, up=(0.0, -1.0, 0.0))
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    return View(name, K, p.R, p.t, w, h)


def _render_plane(v: View, texture, n, d, origin, ex, ey, scale):
    """Image of the textured plane n·X = d as camera ``v`` sees it (exact ray-plane intersection; the
    texture spans the plane with ``scale`` metres per texture pixel along ex, ey from origin), and the
    true z-depth."""
    import cv2

    u, w = np.meshgrid(np.arange(v.width) + 0.5, np.arange(v.height) + 0.5)
    rays_c = np.stack([u, w, np.ones_like(u)], -1) @ np.linalg.inv(v.K).T  # z = 1
    rays_w = rays_c @ v.R
    c = v.center
    s = (d - n @ c) / (rays_w @ n)  # X = c + s·ray, and z-depth = s since ray z = 1
    X = c + s[..., None] * rays_w
    tx = ((X - origin) @ ex / scale).astype(np.float32)
    ty = ((X - origin) @ ey / scale).astype(np.float32)
    img = cv2.remap(texture, tx, ty, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return img, s.astype(np.float32)


def _render_slanted_plane(v: View):
    """(image, true z-depth) of the plane scene's textured slanted plane, about 8 m in front, seen by ``v``."""
    import cv2
    from skimage import data

    tex = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    tex = np.tile(tex, (2, 2))
    n = np.array([0.0, -0.2, 1.0])
    n /= np.linalg.norm(n)
    d = 8.0
    ex, ey = np.array([1.0, 0, 0]), np.cross(n, [1.0, 0, 0])
    origin = n * d - 6 * ex - 6 * ey
    return _render_plane(v, tex, n, d, origin, ex, ey, 0.005)


@pytest.fixture(scope="module")
def plane_scene():
    views = [
        _view("ref", [0, 0, 0], [0, 0, 8]),
        _view("a", [0.6, 0, 0], [0, 0, 8]),
        _view("b", [-0.6, 0.1, 0], [0, 0, 8]),
        _view("c", [0, -0.5, 0.2], [0, 0, 8]),
        _view("e", [0.4, 0.4, -0.2], [0, 0, 8]),
    ]
    imgs, depths = {}, {}
    for v in views:
        imgs[v.name], depths[v.name] = _render_slanted_plane(v)
    return views, imgs, depths


def test_plane_sweep_recovers_a_slanted_plane(plane_scene):
    views, imgs, depths = plane_scene
    ref = views[0]
    ref.depth_range = (3.0, 30.0)
    D, _ = dp.depth_map(ref, imgs["ref"], [(v, imgs[v.name]) for v in views[1:]])
    truth = depths["ref"]
    ok = np.isfinite(D)
    rel = np.abs(D[ok] - truth[ok]) / truth[ok]
    assert ok.mean() > 0.8
    assert np.median(rel) < 0.004 and np.mean(rel < 0.01) > 0.93  # measured: 0.28 %, 95 %


def test_splat_moves_a_depth_map_into_another_view(plane_scene):
    views, imgs, depths = plane_scene
    ref, src = views[0], views[1]
    inv = dp.splat_inverse_depth(ref, src, depths[src.name])
    truth = 1.0 / depths[ref.name]
    ok = inv > 0
    assert ok.mean() > 0.85  # the part of the plane that both see
    rel = np.abs(inv[ok] - truth[ok]) / truth[ok]
    assert np.percentile(rel, 99) < 0.01  # the nearest-pixel rounding only


def test_plane_hypothesis_extrapolates_a_plane_exactly(plane_scene):
    views, _, depths = plane_scene
    w = (1.0 / depths["ref"]).astype(np.float32)  # inverse depth is linear in the image on a plane
    w[100:140, 150:200] = 0  # no depth here
    for dx, dy in ((16, 0), (0, -16), (-4, 0)):
        pred = dp.plane_hypothesis(w, dx, dy)
        truth = 1.0 / depths["ref"]
        ok = pred > 0
        assert ok.mean() > 0.8
        assert np.max(np.abs(pred[ok] - truth[ok]) / truth[ok]) < 1e-3
    # a hole is reached from its border: the pixels 16 px inside it get the plane's value
    pred = dp.plane_hypothesis(w, 16, 0)
    assert np.all(pred[110:130, 190:199] > 0)


def test_propagation_fills_a_hole_from_other_views_and_nearby_planes(plane_scene):
    views, imgs, depths = plane_scene
    ref = views[0]
    own = depths["ref"].copy()
    own[60:180, 40:120] = np.nan  # the sweep missed this part
    own[200:230, 200:300] = np.nan
    sources = [(v, imgs[v.name]) for v in views[1:]]
    conf = dp.StereoConf()
    # from planes alone
    D, won = dp.propagate(ref, imgs["ref"], sources, own, [], conf)
    hole = ~np.isfinite(own)
    filled = hole & np.isfinite(D)
    assert filled.sum() > 0.9 * hole.sum() and won["planes"] > 0 and won["views"] == 0
    rel = np.abs(D[filled] - depths["ref"][filled]) / depths["ref"][filled]
    assert np.median(rel) < 0.003 and np.mean(rel < 0.01) > 0.95
    # from another view's map alone (a wrong map elsewhere is not taken where the image disagrees)
    D, won = dp.propagate(
        ref,
        imgs["ref"],
        sources,
        own,
        [(views[1], depths["a"]), (views[2], depths["b"] * 1.3)],
        dp.StereoConf(propagation_iterations=0),
    )
    filled = hole & np.isfinite(D)
    assert filled.sum() > 0.85 * hole.sum() and won["views"] > 0
    rel = np.abs(D[filled] - depths["ref"][filled]) / depths["ref"][filled]
    assert np.mean(rel < 0.01) > 0.95
    kept = ~hole
    changed = ~(np.abs(D[kept] - own[kept]) / own[kept] < 0.01)
    assert changed.mean() < 0.01  # the right depths stay (measured: 0.1 % changed, on the image border)


def test_fusion_drops_inconsistent_depths(plane_scene):
    views, imgs, depths = plane_scene
    vs = views[:4]
    for v in vs:
        v.sources = [o.name for o in vs if o is not v]
    bad = depths["ref"].copy()
    bad[60:160, 80:240] *= 1.2  # a wrong patch in one view
    others = {v.name: (v, depths[v.name]) for v in vs[1:]}
    rgb = np.repeat((imgs["ref"][..., None] * 255).astype(np.uint8), 3, axis=2)
    pts, cols, nrm = fu.fuse_view(vs[0], bad, rgb, others, fu.FusionConf(min_consistent=2))
    n = np.array([0.0, -0.2, 1.0]) / np.linalg.norm([0.0, -0.2, 1.0])
    dist = np.abs(pts @ n - 8.0)
    assert len(pts) > 0.5 * (bad.size - 100 * 160)
    assert dist.max() < 0.05  # no point of the wrong patch survives
    assert len(pts) < bad.size - 0.9 * 100 * 160
    fin = np.isfinite(nrm).all(axis=1)  # normals need both neighbours: not on the image border
    assert fin.mean() > 0.98 and np.all(np.abs(nrm[fin] @ n) > 0.99)


def test_poisson_trimming_removes_invented_surface():
    import open3d as o3d

    from refpose.mvs.mesh import MeshConf, poisson_mesh

    rng = np.random.default_rng(0)
    P = np.c_[rng.uniform(0, 2, (20000, 2)), np.zeros(20000)]  # a 2 m square at z = 0
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pcd.normals = o3d.utility.Vector3dVector(np.tile([0, 0, 1.0], (len(P), 1)))
    pcd.colors = o3d.utility.Vector3dVector(np.full((len(P), 3), 0.5))
    mesh, stats = poisson_mesh(pcd, MeshConf(poisson_depth=7, trim_distance=0.05))
    V = np.asarray(mesh.vertices)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(P).query(V)
    assert stats["trimmed_vertices"] > 0 and len(V) > 100
    assert d.max() <= 0.05
    untrimmed, _ = poisson_mesh(pcd, MeshConf(poisson_depth=7, trim_distance=1e9, density_quantile=0.0))
    assert cKDTree(P).query(np.asarray(untrimmed.vertices))[0].max() > 0.05  # Poisson alone invents surface


def test_two_view_middlebury_motorcycle():
    """The depth estimator's cost and aggregation as a two-view matcher on real images with ground
    truth (Middlebury 2014 motorcycle, as scikit-image ships it), beside OpenCV's SGBM."""
    import cv2
    from skimage import data

    left, right, gt = data.stereo_motorcycle()
    known = np.isfinite(gt)
    D = stereo.disparity_two_view(left, right, max_disp=80)
    est = known & np.isfinite(D)
    density = est.sum() / known.sum()
    bad2 = float(np.mean(np.abs(D[est] - gt[est]) > 2.0))
    sgbm = (
        cv2.StereoSGBM_create(
            0, 96, 5, P1=8 * 3 * 25, P2=32 * 3 * 25, disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2
        )
        .compute(left, right)
        .astype(np.float32)
        / 16
    )
    s_est = known & (sgbm >= 0)
    s_bad2 = float(np.mean(np.abs(sgbm[s_est] - gt[s_est]) > 2.0))
    print(f"refpose: bad-2.0 {bad2:.3f} at density {density:.3f}; SGBM: {s_bad2:.3f} at {s_est.sum() / known.sum():.3f}")
    assert density >= 0.85 and bad2 <= 0.07


def test_backend_resolution():
    import pycolmap

    from refpose.errors import InputError
    from refpose.mvs.pipeline import backend

    assert backend("cpu") == "cpu"
    assert backend("auto") == ("colmap" if pycolmap.has_cuda else "cpu")
    if not pycolmap.has_cuda:
        with pytest.raises(InputError, match="no CUDA"):
            backend("colmap")


def test_views_without_sources_are_skipped_and_empty_fusion_is_an_error(plane_scene):
    from refpose.errors import RefposeError
    from refpose.mvs.fusion import FusionConf
    from refpose.mvs.pipeline import fuse_all, skip_reason

    views, imgs, depths = plane_scene
    lonely = View("lonely", views[0].K, views[0].R, views[0].t, 320, 240, depth_range=(1, 10), sources=[])
    assert "no source view" in skip_reason(lonely)
    assert "depth range" in skip_reason(View("x", views[0].K, views[0].R, views[0].t, 320, 240, sources=["a"]))
    vs = {v.name: v for v in views[:3]}
    for v in vs.values():
        v.sources = [o for o in vs if o != v.name]
    rgb = lambda n: np.repeat((imgs[n][..., None] * 255).astype(np.uint8), 3, axis=2)  # noqa: E731
    pcd, n_raw, per_view = fuse_all(vs, {n: depths[n] for n in vs}, rgb, FusionConf(min_consistent=2, voxel=0.05))
    assert len(pcd.points) > 1000 and set(per_view) == set(vs)
    with pytest.raises(RefposeError, match="fused point cloud is empty"):
        fuse_all(vs, {n: depths[n] for n in vs}, rgb, FusionConf(min_consistent=3))  # only 2 sources each


def test_fusion_on_two_threads_runs_in_two_processes_and_gives_the_same_cloud(plane_scene, tmp_path, monkeypatch):
    """``threads`` reaches fusion: with 2 the views are fused in two forked worker processes (each with
    its own normal maps for the grazing gain), and the cloud is the one a single process makes. Its
    normals only agree to float32 rounding: a view's own normal map is float64 unless another view's
    fusion cached it (float32), and which views a process has fused before differs."""
    import dataclasses
    import os

    from refpose.mvs.pipeline import fuse_all

    views, imgs, depths = plane_scene
    vs = {v.name: dataclasses.replace(v, sources=[o.name for o in views if o.name != v.name]) for v in views}
    rgb = lambda n: np.repeat((imgs[n][..., None] * 255).astype(np.uint8), 3, axis=2)  # noqa: E731
    real = fu.fuse_view

    def fuse_view(*a, **kw):  # notes the process that fuses each view (the forked workers inherit it)
        with open(tmp_path / "pids", "a") as f:
            f.write(f"{os.getpid()}\n")
        return real(*a, **kw)

    monkeypatch.setattr(fu, "fuse_view", fuse_view)
    conf = fu.FusionConf(min_consistent=2, voxel=0.02, max_grazing_gain=2.0)
    clouds = {}
    for threads in (1, 2):
        (tmp_path / "pids").write_text("")
        clouds[threads] = fuse_all(vs, depths, rgb, conf, threads)
        pids = set((tmp_path / "pids").read_text().split())
        assert len((tmp_path / "pids").read_text().split()) == len(vs)
        assert pids == {str(os.getpid())} if threads == 1 else (len(pids) <= 2 and str(os.getpid()) not in pids)
    (one, n1, per1), (two, n2, per2) = clouds[1], clouds[2]
    assert n1 == n2 and per1 == per2 and n1 > 1000
    for a in ("points", "colors"):
        assert np.array_equal(np.asarray(getattr(one, a)), np.asarray(getattr(two, a))), a
    assert np.allclose(np.asarray(one.normals), np.asarray(two.normals), rtol=0, atol=1e-6)


def test_plane_directions_of_a_street_corner():
    """Up from upright cameras, and the two facade normals from noisy points on two walls and the ground."""
    from refpose.mvs.workspace import plane_directions

    rng = np.random.default_rng(1)
    a = np.radians(25.0)
    f1, f2 = np.array([np.cos(a), np.sin(a), 0.0]), np.array([-np.sin(a), np.cos(a), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    s, t = rng.uniform(-5, 5, (2, 3000))
    h = rng.uniform(0, 8, 3000)
    walls = np.r_[(6 * f1 + s[:, None] * f2 + h[:, None] * up), (-4 * f2 + t[:, None] * f1 + h[:, None] * up)]
    ground = rng.uniform(-5, 5, (3000, 1)) * f1 + rng.uniform(-5, 5, (3000, 1)) * f2
    P = np.r_[walls, ground] + rng.normal(0, 0.01, (9000, 3))
    # camera image y axes point down, with a little roll and pitch
    ys = np.array([-up + rng.normal(0, 0.05, 3) for _ in range(20)])
    d = plane_directions(P, ys)
    assert len(d) == 3
    assert np.degrees(np.arccos(d[0] @ up)) < 4
    got = sorted(d[1:], key=lambda n: -abs(n @ f1))
    assert np.degrees(np.arccos(abs(got[0] @ f1))) < 1.0 and np.degrees(np.arccos(abs(got[1] @ f2))) < 1.0
    assert len(plane_directions(P, np.array([[0, -1.0, 0], [0, 1.0, 0]]))) == 0  # not upright: no directions


def _street_scene(texture, contrast=1.0, noise=0.0, seed=0):
    """A textured ground plane z = 0 seen from 1.6 m height at a grazing angle, by a reference and four
    source cameras moving along the street."""
    rng = np.random.default_rng(seed)
    tex = 0.5 + contrast * (texture - texture.mean())
    n, d = np.array([0.0, 0.0, 1.0]), 0.0
    views = []
    for i, (x, y) in enumerate([(0, 0), (0.8, 0.1), (-0.8, -0.1), (0.2, 1.0), (-0.2, -1.0)]):
        c = np.array([x, y, 1.6])
        p = Pose.look_at(c, c + np.array([0.0, 10.0, -1.6]), up=(0.0, 0.0, -1.0))
        K = np.array([[250.0, 0, 160], [0, 250.0, 120], [0, 0, 1.0]])
        views.append(View(f"v{i}", K, p.R, p.t, 320, 240))
    imgs, depths = {}, {}
    for v in views:
        img, z = _render_plane(v, tex, n, d, np.array([-20.0, -5.0, 0.0]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), 0.01)
        z[~(z > 0) | (z > 60)] = np.nan
        imgs[v.name] = np.clip(img + rng.normal(0, noise, img.shape), 0, 1).astype(np.float32) if noise else img
        depths[v.name] = z
    return views, imgs, depths


def _accuracy(D, truth):
    ok = np.isfinite(truth)
    est = ok & np.isfinite(D)
    return est.sum() / ok.sum(), float(np.mean(np.abs(D[est] - truth[est]) / truth[est] < 0.01)) if est.any() else 0.0


def test_ground_plane_family_recovers_a_street_at_a_grazing_angle():
    """The fronto-parallel sweep alone against one with the ground's plane family, on a street seen
    from eye height: the family's planes warp the window as the ground does."""
    import cv2
    from skimage import data

    tex = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    views, imgs, depths = _street_scene(np.tile(tex, (3, 3)))
    ref = views[0]
    ref.depth_range = (1.5, 60.0)
    srcs = [(v, imgs[v.name]) for v in views[1:]]
    n_cam = -(ref.R @ np.array([0.0, 0.0, 1.0]))  # planes below the camera: n·X = δ with δ the height
    fronto = dp.depth_map(ref, imgs["v0"], srcs, dp.StereoConf(plane_families=False))[0]
    ref.families = [(n_cam, 0.8, 2.4)]
    family = dp.depth_map(ref, imgs["v0"], srcs, dp.StereoConf())[0]
    dens_f, acc_f = _accuracy(fronto, depths["v0"])
    dens_g, acc_g = _accuracy(family, depths["v0"])
    print(f"fronto only: density {dens_f:.2f}, within 1 % {acc_f:.2f}; with the ground family: {dens_g:.2f}, {acc_g:.2f}")
    assert dens_g * acc_g > 0.7 and dens_g * acc_g > dens_f * acc_f + 0.15  # measured: 0.75 against 0.48


def test_weak_texture_matches_with_a_low_flatness_threshold():
    """A wall with ±1.5 grey levels of texture under 0.4 grey levels of noise: a window is only flat
    (no NCC) below ``ncc_eps``; the old threshold (1e-4, about 2.5 grey levels) saw nothing there."""
    import cv2
    from skimage import data

    tex = cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    tex = cv2.GaussianBlur(np.tile(tex, (2, 2)), (0, 0), 2.0)
    weak = 0.5 + (tex - tex.mean()) * (1.5 / 255) / tex.std()
    n = np.array([0.0, -0.2, 1.0]) / np.linalg.norm([0.0, -0.2, 1.0])
    ex, ey = np.array([1.0, 0, 0]), np.cross(n, [1.0, 0, 0])
    origin = n * 8.0 - 6 * ex - 6 * ey
    views = [
        _view("ref", [0, 0, 0], [0, 0, 8]),
        _view("a", [0.6, 0, 0], [0, 0, 8]),
        _view("b", [-0.6, 0.1, 0], [0, 0, 8]),
        _view("c", [0, -0.5, 0.2], [0, 0, 8]),
    ]
    rng = np.random.default_rng(0)
    imgs = {}
    for v in views:
        img, z = _render_plane(v, weak, n, 8.0, origin, ex, ey, 0.005)
        imgs[v.name] = (img + rng.normal(0, 0.4 / 255, img.shape)).astype(np.float32)
        if v.name == "ref":
            truth = z
    ref = views[0]
    ref.depth_range = (3.0, 30.0)
    srcs = [(v, imgs[v.name]) for v in views[1:]]
    dens, acc = _accuracy(dp.depth_map(ref, imgs["ref"], srcs, dp.StereoConf())[0], truth)
    dens_old, _ = _accuracy(dp.depth_map(ref, imgs["ref"], srcs, dp.StereoConf(ncc_eps=1e-4))[0], truth)
    print(f"weak texture: density {dens:.2f}, within 1 % {acc:.2f}; with ncc_eps 1e-4: density {dens_old:.2f}")
    assert dens > 0.7 and acc > 0.9 and dens_old < 0.2


def test_fusion_drops_a_surface_that_other_views_see_through(plane_scene):
    """Two views agree on a surface 20 % in front of the true plane, two others see the plane behind it:
    a consistent but false surface, removed by the free-space test (Merrell et al. 2007)."""
    views, imgs, depths = plane_scene
    vs = views[:4]
    for v in vs:
        v.sources = [o.name for o in vs if o is not v]
    n = np.array([0.0, -0.2, 1.0]) / np.linalg.norm([0.0, -0.2, 1.0])

    def plane_depth(v, d):  # z-depth of the plane n·X = d in view v (rays with z = 1)
        u, w = np.meshgrid(np.arange(v.width) + 0.5, np.arange(v.height) + 0.5)
        rays = (np.stack([u, w, np.ones_like(u)], -1) @ np.linalg.inv(v.K).T) @ v.R
        return ((d - n @ v.center) / (rays @ n)).astype(np.float32)

    false = {v.name: plane_depth(v, 6.4) for v in vs[:2]}
    others = {"a": (vs[1], false["a"]), "b": (vs[2], depths["b"]), "c": (vs[3], depths["c"])}
    rgb = np.repeat((imgs["ref"][..., None] * 255).astype(np.uint8), 3, axis=2)
    kept, _, _ = fu.fuse_view(vs[0], false["ref"], rgb, others, fu.FusionConf())
    assert len(kept) < 0.06 * false["ref"].size  # measured 3.8 %: where b and c do not see it
    lenient, _, _ = fu.fuse_view(vs[0], false["ref"], rgb, others, fu.FusionConf(max_violations_ratio=2.0))
    assert len(lenient) > 0.5 * false["ref"].size  # only the free-space test removed them
    true_pts, _, _ = fu.fuse_view(
        vs[0], depths["ref"], rgb, {k: (vs[i + 1], depths[k]) for i, k in enumerate("abc")}, fu.FusionConf()
    )
    assert len(true_pts) > 0.9 * depths["ref"].size and np.abs(true_pts @ n - 8.0).max() < 0.05


def test_grazing_gain_confirms_a_street_within_its_normal_tolerance():
    """A street seen from eye height and a wall seen head-on, each depth map 2 % too deep along the rays,
    against the true map of a second view: COLMAP's fixed 1 % rejects both; with the grazing gain the
    tolerances grow by 1/cos(incidence), so the street's points (2 % along rays that meet it at a few
    degrees, a few millimetres along its normal) are confirmed, the wall's are not."""

    def plane_depth(v, n, d):
        u, w = np.meshgrid(np.arange(v.width) + 0.5, np.arange(v.height) + 0.5)
        rays_w = (np.stack([u, w, np.ones_like(u)], -1) @ np.linalg.inv(v.K).T) @ v.R
        with np.errstate(divide="ignore"):
            s = (d - n @ v.center) / (rays_w @ n)
        s[~(s > 0) | (s > 40)] = np.nan
        return s.astype(np.float32)

    cases = {
        "street": (np.array([0.0, 1.0, 0.0]), 1.6, [0, 1.6, 20]),  # y is down: the ground 1.6 m below
        "wall": (np.array([0.0, 0.0, 1.0]), 10.0, [0, 0, 10]),
    }
    kept = {}
    for case, (n, d, target) in cases.items():
        ref, src = _view("ref", [0, 0, 0], target), _view("src", [0.8, 0, 0.5], target)
        ref.sources = ["src"]
        true_ref, true_src = plane_depth(ref, n, d), plane_depth(src, n, d)
        D = true_ref * 1.02
        rgb = np.zeros((ref.height, ref.width, 3), np.uint8)
        far = np.isfinite(D) & (true_ref > 8)
        for gain in (1.0, 4.0):
            pts, _, _ = fu.fuse_view(
                ref,
                np.where(far, D, np.nan),
                rgb,
                {"src": (src, true_src)},
                fu.FusionConf(max_grazing_gain=gain, free_space_margin=1.0),
            )
            kept[case, gain] = len(pts) / far.sum()
    assert kept["street", 1.0] < 0.2 and kept["street", 4.0] > 0.9  # measured: 0.11, 0.94
    assert kept["wall", 1.0] < 0.01 and kept["wall", 4.0] < 0.01  # measured: 0, 0
    # the gain applies only where the confirming view's surface normal agrees with the point's: a source
    # normal map tilted 30° from the street's (as a wrong depth's noisy normals are) gets the fixed tolerances
    n, d, target = cases["street"]
    ref, src = _view("ref", [0, 0, 0], target), _view("src", [0.8, 0, 0.5], target)
    ref.sources = ["src"]
    true_ref, true_src = plane_depth(ref, n, d), plane_depth(src, n, d)
    D = true_ref * 1.02
    far = np.isfinite(D) & (true_ref > 8)
    rgb = np.zeros((ref.height, ref.width, 3), np.uint8)
    up = -n  # the normals face the cameras, which are above the street (y is down)
    tilted = np.array([0.0, -np.cos(np.radians(30)), np.sin(np.radians(30))])
    by_normal = {}
    for label, ns in (("true", up), ("tilted", tilted)):
        normals = {"src": np.broadcast_to(ns, (src.height, src.width, 3)).astype(np.float32)}
        pts, _, _ = fu.fuse_view(
            ref,
            np.where(far, D, np.nan),
            rgb,
            {"src": (src, true_src)},
            fu.FusionConf(max_grazing_gain=4.0, free_space_margin=1.0),
            normals,
        )
        by_normal[label] = len(pts) / far.sum()
    assert by_normal["true"] > 0.9 and by_normal["tilted"] < 0.2, by_normal  # measured: 0.94, 0.11


def test_near_sources_include_the_view_beside_the_camera():
    """Views in a street whose sparse points all lie on a far facade (60 m): the covisibility score picks
    the views 8–12 m to the side (good triangulation angles there) and passes over the one a metre
    beside the camera, which is the one that sees the blank wall next to it; ``near`` adds it."""
    from types import SimpleNamespace as NS

    from refpose.mvs.workspace import select_sources

    centres = {
        "ref": [0, 0, 0],
        "beside": [1.0, 0, 0.2],
        "left": [-8.0, 0, 5.0],
        "right": [9.0, 0, 4.0],
        "far": [12.0, 0, 2.0],
        "back": [0.5, 0, 2.0],
    }
    views = {n: _view(n, c, [c[0], 0, 60]) for n, c in centres.items()}
    views["back"] = _view("back", centres["back"], [0.5, 0, -60])  # looks the other way
    ids = {n: i for i, n in enumerate(views, 1)}
    rng = np.random.default_rng(0)
    pts = {}
    for k in range(300):
        X = np.array([rng.uniform(-20, 20), rng.uniform(-10, 0), 60.0])
        pts[k] = NS(xyz=X, track=NS(elements=[NS(image_id=ids[n]) for n in views if n != "back"]))
    rec = NS(images={i: NS(image_id=i, name=n) for n, i in ids.items()}, points3D=pts)
    select_sources(rec, views, n=3)
    assert "beside" not in views["ref"].sources
    select_sources(rec, views, n=3, near=1)
    assert views["ref"].sources[0] == "beside" and len(views["ref"].sources) == 3
    assert "back" not in views["ref"].sources  # near, but looking the other way


def test_matching_cost_is_lowest_at_the_true_depth(plane_scene):
    views, imgs, depths = plane_scene
    ref, srcs = views[0], [(v, imgs[v.name]) for v in views[1:]]
    true_w = 1.0 / depths["ref"]
    sw = dp.Sweep(ref, imgs["ref"], srcs, dp.StereoConf())
    costs = [sw.cost(true_w * f) for f in (1.0, 1.05, 0.95)]
    # at the true depth the windows match (1 − NCC ≈ 0), 5 % off they do not
    inner = np.s_[20:-20, 20:-20]
    assert np.median(costs[0][inner]) < 0.02
    assert np.median(costs[1][inner]) > 5 * np.median(costs[0][inner]) and np.median(costs[2][inner]) > 5 * np.median(
        costs[0][inner]
    )


def test_a_pixel_that_only_one_source_sees_gets_that_source_s_cost(plane_scene):
    """Sources "a" (0.6 m to the right) and "left" (looking 20° to the left): the right part of the
    reference's image is in "a" only. There the best-2 cost used to be the mean of "a"'s cost and a miss
    (1), so no depth passed; now it is "a"'s cost alone plus ``single_source_penalty``, and the sweep
    recovers the plane there as well as where both sources see it."""
    import dataclasses

    from refpose.mvs.fusion import _project

    views, imgs, depths = plane_scene
    ref = dataclasses.replace(views[0], depth_range=(3.0, 30.0))
    a = views[1]
    left = _view("left", [-0.6, 0.1, 0], [-3.0, 0, 8])
    left_img, _ = _render_slanted_plane(left)
    truth = depths["ref"]
    # the pixels whose true surface point is outside the image of "left" (an independent projection)
    u, w = np.meshgrid(np.arange(ref.width) + 0.5, np.arange(ref.height) + 0.5)
    X = (np.stack([u, w, np.ones_like(u)], -1).reshape(-1, 3) @ np.linalg.inv(ref.K).T) * truth.reshape(-1, 1)
    p, z = _project(left, (X - ref.t) @ ref.R)
    only_a = ~((z > 0) & (p[:, 0] > -4) & (p[:, 0] < left.width + 4) & (p[:, 1] > -4) & (p[:, 1] < left.height + 4))
    only_a = only_a.reshape(truth.shape)  # (4 px clear of the border of "left")
    only_a[:, :12] = only_a[:, -12:] = False
    only_a[:12] = only_a[-12:] = False
    assert 0.2 < only_a.mean() < 0.6
    srcs = [(a, imgs["a"]), (left, left_img)]
    conf = dp.StereoConf(plane_families=False)
    alone = dp.Sweep(ref, imgs["ref"], [(a, imgs["a"])], conf).cost(1.0 / truth)
    both = dp.Sweep(ref, imgs["ref"], srcs, conf).cost(1.0 / truth)
    old = dp.Sweep(ref, imgs["ref"], srcs, dataclasses.replace(conf, single_source_penalty=-1.0)).cost(1.0 / truth)
    assert np.allclose(both[only_a], np.minimum(alone[only_a] + conf.single_source_penalty, 1.0), atol=1e-6)
    assert np.median(old[only_a]) > 0.5 and np.median(both[only_a]) < 0.1
    for penalty, least, most in ((conf.single_source_penalty, 0.8, 1.0), (-1.0, 0.0, 0.05)):
        D, _ = dp.depth_map(ref, imgs["ref"], srcs, dataclasses.replace(conf, single_source_penalty=penalty))
        good = np.isfinite(D) & (np.abs(D - truth) < 0.01 * truth)
        print(f"single_source_penalty {penalty}: {good[only_a].mean():.3f} of the pixels only \"a\" sees within 1 %")
        assert least <= good[only_a].mean() <= most, (penalty, good[only_a].mean())
        assert good[~only_a & (u > 12) & (u < ref.width - 12) & (w > 12) & (w < ref.height - 12)].mean() > 0.8


def test_coverage_picks_the_sources_that_see_the_edge_of_the_image():
    """The reference's sparse points: 200 in the middle of its image, which views a–d see too, and 60 at
    its edge that only e and f see. Ranked by score the four sources are a–d, and no two of them see the
    edge; chosen for coverage they are two of a–d (the middle seen twice) and e and f."""
    from types import SimpleNamespace as NS

    from refpose.mvs.workspace import select_sources

    centres = {
        "ref": [0, 0, 0],
        "a": [2, 0, 0],
        "b": [-2, 0, 0],
        "c": [0, 2, 0],
        "d": [0, -2, 0],
        "e": [3, 1, 0],
        "f": [-3, 1, 0],
    }
    views = {n: _view(n, c, [c[0], c[1], 20]) for n, c in centres.items()}
    ids = {n: i for i, n in enumerate(views, 1)}
    rng = np.random.default_rng(0)
    pts = {}
    for k in range(260):
        middle = k < 200
        X = (
            np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 20.0])
            if middle
            else np.array([rng.uniform(8, 10), rng.uniform(-3, 3), 20.0])
        )
        seen = ["ref"] + (["a", "b", "c", "d"] if middle else ["e", "f"])
        pts[k] = NS(xyz=X, track=NS(elements=[NS(image_id=ids[n]) for n in seen]))
    rec = NS(images={i: NS(image_id=i, name=n) for n, i in ids.items()}, points3D=pts)
    select_sources(rec, views, n=4)
    assert sorted(views["ref"].sources) == ["a", "b", "c", "d"]
    select_sources(rec, views, n=4, coverage=True)
    chosen = views["ref"].sources
    assert sorted(chosen[2:]) == ["e", "f"] and set(chosen[:2]) <= {"a", "b", "c", "d"}, chosen


def test_fusion_confirms_with_the_stereo_sources_of_each_map(tmp_path, plane_scene):
    """The confirming views of a view are the covisibility neighbours plus the sources its depth map was
    computed with (stored in the map file), without duplicates, the view itself or unknown views."""
    import dataclasses

    from refpose.mvs.pipeline import _map_file, _save_depth, load_depth_maps

    views, imgs, depths = plane_scene
    vs = {v.name: dataclasses.replace(v, depth_range=(1.0, 20.0), sources=[]) for v in views}
    vs["ref"].sources = ["a", "c", "gone", "ref"]  # as the depth step stored them ("gone" has no view now)
    _save_depth(_map_file(tmp_path, "ref"), vs["ref"], depths["ref"])
    vs["a"].sources = ["b"]
    _save_depth(_map_file(tmp_path, "a"), vs["a"], depths["a"])
    vs["ref"].sources, vs["a"].sources = ["e", "a"], ["ref"]  # the covisibility neighbours fusion chose
    got = load_depth_maps(tmp_path, vs)
    assert set(got) == {"ref", "a"} and np.array_equal(got["ref"], depths["ref"], equal_nan=True)
    assert vs["ref"].sources == ["e", "a", "c"] and vs["a"].sources == ["ref", "b"]
    assert vs["b"].sources == []  # no map: unchanged


def test_a_mesh_that_cannot_serve_is_an_error_naming_it(tmp_path):
    """rule mvs_mesh checks the mesh it writes (refpose.mvs.mesh.check_mesh): random bytes, half a file,
    zero faces, no vertex colours, a non-finite vertex and a face naming a vertex that is not there are its
    error, not a failure of every query."""
    import open3d as o3d

    from refpose.errors import RefposeError
    from refpose.mvs.mesh import check_mesh

    sphere = o3d.geometry.TriangleMesh.create_sphere(1.0, 20)
    sphere.vertex_colors = o3d.utility.Vector3dVector(np.full((len(sphere.vertices), 3), 0.5))
    good = tmp_path / "good.ply"
    o3d.io.write_triangle_mesh(str(good), sphere)
    assert check_mesh(good) == {"vertices": len(sphere.vertices), "faces": len(sphere.triangles)}
    data = good.read_bytes()
    cases = {
        "random.ply": (np.random.default_rng(0).bytes(5000), r"not a PLY file"),
        "half.ply": (
            data[: len(data) // 2],
            r"truncated or corrupt: its header declares \d+ (vertices|faces), \d+ could be read",
        ),
        "cut.ply": (data[: int(len(data) * 0.95)], r"truncated or corrupt: its header declares \d+ faces, \d+ could be read"),
        "empty.ply": (b"", r"not a PLY file"),
    }
    for name, (content, problem) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(RefposeError, match=rf"^.*{name}: the mesh cannot serve the refinement: {problem}"):
            check_mesh(tmp_path / name)
    points = o3d.geometry.TriangleMesh(sphere)
    points.triangles = o3d.utility.Vector3iVector(np.zeros((0, 3), np.int32))
    o3d.io.write_triangle_mesh(str(tmp_path / "nofaces.ply"), points)
    with pytest.raises(RefposeError, match=r"mesh.ply: the mesh has no faces"):
        check_mesh(tmp_path / "nofaces.ply", shown_as="results/x/mesh/mesh.ply")
    grey = o3d.geometry.TriangleMesh(sphere)
    grey.vertex_colors = o3d.utility.Vector3dVector(np.zeros((0, 3)))
    o3d.io.write_triangle_mesh(str(tmp_path / "grey.ply"), grey)
    with pytest.raises(RefposeError, match=r"grey.ply: the mesh has no vertex colours"):
        check_mesh(tmp_path / "grey.ply")
    with pytest.raises(RefposeError, match=r"missing.ply: the mesh cannot serve the refinement: mesh not found"):
        check_mesh(tmp_path / "missing.ply")
    # Open3D reads these without a word: a NaN coordinate, and a face naming vertex 10**6, which is not there
    nan = o3d.geometry.TriangleMesh(sphere)
    V = np.asarray(nan.vertices).copy()
    V[[7, 9], 1] = np.nan
    nan.vertices = o3d.utility.Vector3dVector(V)
    o3d.io.write_triangle_mesh(str(tmp_path / "nan.ply"), nan)
    with pytest.raises(
        RefposeError,
        match=rf"nan.ply: the mesh cannot serve the refinement: 2 of {len(V)} vertices have a non-finite coordinate \(first: vertex 7, ",
    ):
        check_mesh(tmp_path / "nan.ply")
    far = o3d.geometry.TriangleMesh(sphere)
    F = np.asarray(far.triangles).copy()
    F[5, 2] = 10**6
    far.triangles = o3d.utility.Vector3iVector(F)
    o3d.io.write_triangle_mesh(str(tmp_path / "far.ply"), far)
    with pytest.raises(
        RefposeError,
        match=rf"far.ply: .*: 1 of {len(F)} faces name a vertex that does not exist \(first: face 5, vertices \[\d+, \d+, 1000000\]; the mesh has {len(V)} vertices\)",
    ):
        check_mesh(tmp_path / "far.ply")


def test_run_mesh_refuses_to_publish_a_mesh_without_faces(tmp_path):
    """A fused cloud whose Poisson surface is trimmed away entirely: an error of the mesh rule, and no mesh.ply."""
    import open3d as o3d

    from refpose.errors import RefposeError
    from refpose.mvs.pipeline import run_mesh

    rng = np.random.default_rng(0)
    P = np.c_[rng.uniform(0, 2, (5000, 2)), np.zeros(5000)]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pcd.normals = o3d.utility.Vector3dVector(np.tile([0, 0, 1.0], (len(P), 1)))
    pcd.colors = o3d.utility.Vector3dVector(np.full((len(P), 3), 0.5))
    o3d.io.write_point_cloud(str(tmp_path / "fused.ply"), pcd)
    out = tmp_path / "mesh.ply"
    with pytest.raises(RefposeError, match=rf"{out}: the mesh has no faces"):
        run_mesh(tmp_path / "fused.ply", out, {"poisson_depth": 6, "trim_distance": 1e-9})
    assert not out.exists()


def test_isolated_points_are_dropped_before_poisson_and_the_surface_stays():
    """drop_isolated against a brute-force count: on a square of points 3 cm apart (the fused cloud's
    voxel grid) with floaters 0.3-1 m above it, exactly the points whose 8th nearest other point is
    farther than the radius go: every floater, no point of the square. The cleaned cloud's mesh keeps
    the square covered and has nothing above it."""
    import open3d as o3d

    from refpose.mvs.mesh import MeshConf, drop_isolated, poisson_mesh

    rng = np.random.default_rng(1)
    g = np.arange(0, 2, 0.03)
    square = np.c_[np.stack(np.meshgrid(g, g), -1).reshape(-1, 2), np.zeros(len(g) ** 2)]
    floaters = np.c_[rng.uniform(0.2, 1.8, (40, 2)), rng.uniform(0.3, 1.0, 40)]
    P = np.r_[square, floaters]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    pcd.normals = o3d.utility.Vector3dVector(np.tile([0, 0, 1.0], (len(P), 1)))
    pcd.colors = o3d.utility.Vector3dVector(np.full((len(P), 3), 0.5))
    D = np.linalg.norm(P[:, None] - P[None], axis=-1)
    eighth = np.sort(D, axis=1)[:, 8]  # column 0 is the point itself
    kept, dropped = drop_isolated(pcd, 8, 0.12)
    assert dropped == int((eighth > 0.12).sum()) == len(floaters)
    np.testing.assert_array_equal(np.asarray(kept.points), P[eighth <= 0.12])
    conf = MeshConf(poisson_depth=7, trim_distance=0.05, outlier_neighbours=8, outlier_radius_m=0.12)
    clean, stats = poisson_mesh(pcd, conf)
    assert stats["isolated_points"] == len(floaters)
    V = np.asarray(clean.vertices)
    assert np.abs(V[:, 2]).max() < 0.05  # nothing wrapped around the floaters
    from scipy.spatial import cKDTree

    assert np.percentile(cKDTree(V).query(square)[0], 99) < 0.03  # the square is still there
