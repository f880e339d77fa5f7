"""The refinement's geometry against independent computations, its acceptance and failure paths, and
the feature registry."""

import json

import numpy as np
import pytest

from refpose import io
from refpose.cameras import make_camera
from refpose.poses import Pose, perturb, pose_difference
from refpose.refine import RefineConf, Refiner, effective_inliers, lift, run_query, solve_pose

# --- effective inliers ---------------------------------------------------------------------------


def test_effective_inliers_counts_cells_not_points():
    assert effective_inliers(np.zeros((0, 2))) == 0
    # 100 points in one cell count once
    assert effective_inliers(np.random.default_rng(0).uniform(0, 49.9, (100, 2))) == 1
    # the cell edges: 49.99 and 50.0 are in different cells, (0, 0) and (0, 99) too
    pts = np.array([[49.99, 10], [50.0, 10], [0, 0], [0, 99], [10, 60]])
    assert effective_inliers(pts, 50) == 3  # cell (0,0): 49.99 and (0, 0); (1,0): 50; (0,1): (0, 99) and (10, 60)
    # a 10 x 8 grid of points, one per 50 px cell, plus duplicates: 80
    g = np.stack(np.meshgrid(np.arange(10) * 50 + 25, np.arange(8) * 50 + 25), -1).reshape(-1, 2)
    assert effective_inliers(np.concatenate([g, g + 3]), 50) == 80
    assert effective_inliers(g, 100) == 20  # 5 x 4 cells of 100 px


# --- lifting through rendered depth ----------------------------------------------------------------


def plane_depth(camera, n_cam, d):
    """z-depth at every pixel centre of the plane n·X = d (camera frame), computed per ray."""
    from refpose.cameras import pixel_grid

    rays = np.asarray(camera.cam_from_img(pixel_grid(camera.width, camera.height)))
    r = np.concatenate([rays, np.ones((len(rays), 1))], 1)
    return (d / (r @ n_cam)).reshape(camera.height, camera.width).astype(np.float32)


def test_lift_puts_points_on_the_rendered_plane():
    cam = make_camera("PINHOLE", 320, 240, [300, 310, 160.3, 119.7])
    n = np.array([0.3, -0.2, 1.0])
    n /= np.linalg.norm(n)
    depth = plane_depth(cam, n, 6.0)
    pose = Pose.look_at([1.0, 2.0, 1.5], [10, 3, 1.0])
    rng = np.random.default_rng(1)
    kp = rng.uniform([2, 2], [317, 237], (500, 2))
    X, ok = lift(kp, depth, cam, pose)
    assert ok.all()
    Xc = pose.transform(X)
    assert np.abs(Xc @ n - 6.0).max() < 1e-3  # on the plane (float32 depth)
    # and on the rays of the keypoints: reprojection at the keypoint (COLMAP convention +0.5)
    uv = np.asarray(cam.img_from_cam(Xc)) - 0.5
    assert np.abs(uv - kp).max() < 1e-3


def test_lift_skips_invalid_pixels_and_depth_edges():
    cam = make_camera("PINHOLE", 100, 80, [90, 90, 50, 40])
    depth = np.full((80, 100), 5.0, np.float32)
    depth[:, 60:] = 9.0  # a depth edge between columns 59 and 60
    depth[10:20, 10:20] = np.nan  # no surface
    kp = np.array([[30.2, 40.0], [59.5, 40.0], [70.0, 40.0], [15.0, 15.0], [9.5, 9.5], [-0.5, 3], [99.5, 3]])
    X, ok = lift(kp, depth, cam, Pose.identity())
    assert ok.tolist() == [True, False, True, False, False, False, False]
    assert np.allclose(X[[0, 2], 2], [5.0, 9.0])


def test_lift_with_distortion_matches_the_ray_plane_intersection():
    cam = make_camera("SIMPLE_RADIAL", 400, 300, [350, 200, 150, -0.05])
    n = np.array([0.0, 0.0, 1.0])
    depth = plane_depth(cam, n, 8.0)  # fronto-parallel: z = 8 everywhere, exact under any interpolation
    kp = np.random.default_rng(2).uniform([1, 1], [398, 298], (300, 2))
    X, ok = lift(kp, depth, cam, Pose.identity())
    assert ok.all() and np.allclose(X[:, 2], 8.0, atol=1e-4)
    assert np.abs(np.asarray(cam.img_from_cam(X)) - 0.5 - kp).max() < 1e-3


# --- pose from correspondences ----------------------------------------------------------------------


def test_solve_pose_recovers_a_known_pose_from_synthetic_correspondences():
    cam = make_camera("SIMPLE_RADIAL", 800, 600, [700, 400, 300, 0.01])
    truth = Pose.look_at([3, -4, 1.6], [0, 5, 2])
    rng = np.random.default_rng(3)
    Xc = np.stack([rng.uniform(-4, 4, 300), rng.uniform(-3, 3, 300), rng.uniform(5, 20, 300)], 1)
    X = (Xc - truth.t) @ truth.R
    uv = np.asarray(cam.img_from_cam(Xc)) + rng.normal(0, 0.3, (300, 2))
    uv[:60] = rng.uniform([0, 0], [800, 600], (60, 2))  # 20 % outliers
    pose, inl, _ = solve_pose(uv, X, cam, RefineConf())
    dpos, drot = pose_difference(pose, truth)
    assert dpos < 0.02 and drot < 0.05
    assert inl[60:].mean() > 0.98 and inl[:60].mean() < 0.1


# --- the loop on the tiny preset, rendered from the true geometry ----------------------------------


class TruthMesh:
    """The renderer interface over the generator's true town (textured, day lighting): an
    independent check of the loop's geometry, since the rendering is exact."""

    def __init__(self, preset="tiny", seed=1):
        from refpose.synthetic.render import TruthRenderer, linear_to_srgb
        from refpose.synthetic.scene import PRESETS, _rng
        from refpose.synthetic.town import build_town

        self.srgb = linear_to_srgb
        self.r = TruthRenderer(build_town(PRESETS[preset][0], _rng(seed, "town")))

    def render(self, camera, pose):
        radiance, depth, cov = self.r.render(camera, pose, "day", np.random.default_rng(0))
        rgb = (np.clip(self.srgb(np.clip(radiance, 0, None)), 0, 1) * 255 + 0.5).astype(np.uint8)
        return rgb, np.where((depth > 0) & (cov > 0.99), depth, np.nan).astype(np.float32)


@pytest.fixture(scope="module")
def truth_refiner():
    from refpose import features

    return Refiner(TruthMesh(), *features.make("xfeat"), RefineConf())


def test_loop_recovers_a_known_pose_from_a_perturbed_one(tiny_dataset, truth_refiner):
    gt = io.read_poses(tiny_dataset / "ground_truth" / "poses.txt")
    cams = io.read_cameras(tiny_dataset / "queries_with_intrinsics.txt")
    rng = np.random.default_rng(4)
    for q in list(cams)[:2]:
        start = perturb(gt[q], 0.5, 3.0, rng)
        res = truth_refiner.refine(io.read_image(tiny_dataset / "images" / q), cams[q], start)
        assert res.status == "accepted", (q, res.reason)
        dpos, drot = pose_difference(res.pose, gt[q])
        assert dpos < 0.03 and drot < 0.15, (q, dpos, drot)
        it = res.iterations
        sel = it[res.selected_iteration - 1]
        assert 1 <= len(it) <= 5 and sel["effective_inliers"] == max(i["effective_inliers"] for i in it) > 10
        assert {"render", "extract", "match", "solve", "total"} <= set(it[0]["seconds"])
        assert res.inliers is not None and len(res.inliers["u"]) == sel["inliers"]
        # the stored inliers reproject under the final pose within the RANSAC threshold
        X = np.stack([res.inliers["X"], res.inliers["Y"], res.inliers["Z"]], 1)
        uv = np.asarray(cams[q].img_from_cam(res.pose.transform(X)))
        assert np.median(np.linalg.norm(uv - np.stack([res.inliers["u"], res.inliers["v"]], 1), axis=1)) < 3.0


def test_acceptance_threshold_decides_the_status(tiny_dataset, truth_refiner):
    # one TruthMesh per module: pyrender's EGL clean-up of a second one terminates the display the first uses

    gt = io.read_poses(tiny_dataset / "ground_truth" / "poses.txt")
    q, cam = next(iter(io.read_cameras(tiny_dataset / "queries_with_intrinsics.txt").items()))
    img = io.read_image(tiny_dataset / "images" / q)
    strict = Refiner(
        truth_refiner.renderer,
        truth_refiner.extractor,
        truth_refiner.matcher,
        RefineConf(min_effective_inliers=10_000, num_iterations=1),
    )
    res = strict.refine(img, cam, gt[q])
    assert res.status == "failed" and "needs > 10000" in res.reason
    assert res.pose is res.initial_pose and res.inliers is None


def test_fallback_configuration_is_tried_when_the_first_fails(tiny_dataset, truth_refiner):
    from refpose.features import Extractor

    class Blind(Extractor):  # finds nothing: the first configuration fails
        def _extract(self, rgb):
            return np.zeros((0, 2)), np.zeros((0, 64)), np.zeros(0), None

    gt = io.read_poses(tiny_dataset / "ground_truth" / "poses.txt")
    q, cam = next(iter(io.read_cameras(tiny_dataset / "queries_with_intrinsics.txt").items()))
    conf = RefineConf(features="blind", fallback_features="xfeat")
    first = Refiner(truth_refiner.renderer, Blind(), truth_refiner.matcher, conf)
    start = perturb(gt[q], 0.3, 2.0, np.random.default_rng(6))
    out, table, _ = run_query(q, tiny_dataset / "images" / q, cam, start, None, conf, refiner=first)
    assert out["status"] == "accepted" and out["features"] == "xfeat", out["reason"]
    assert len(out["attempts"]) == 1 and out["attempts"][0]["features"] == "blind" and out["attempts"][0]["status"] == "failed"
    assert pose_difference(Pose(out["pose"]["qvec"], out["pose"]["tvec"]), gt[q])[0] < 0.03 and len(table) > 10


# --- bad input ends one query with a status and a reason ------------------------------------------


def test_bad_input_fails_that_query_with_a_reason(tmp_path, small_mesh):
    cam = make_camera("PINHOLE", 160, 120, [150, 150, 80, 60])
    conf = RefineConf(renderer="raycast")
    ok_img = tmp_path / "q.jpg"
    io.write_image(ok_img, np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8))
    # missing image
    out, table, fig = run_query("q/missing.jpg", tmp_path / "missing.jpg", cam, Pose.identity(), small_mesh, conf)
    assert out["status"] == "failed" and "missing.jpg" in out["reason"] and len(table) == 0 and fig.ndim == 3
    # unreadable image
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"not a jpeg")
    out, _, _ = run_query("q/bad.jpg", bad, cam, Pose.identity(), small_mesh, conf)
    assert out["status"] == "failed" and "bad.jpg" in out["reason"]
    # no initial pose
    out, _, _ = run_query("q/none.jpg", ok_img, cam, None, small_mesh, conf)
    assert out["status"] == "skipped" and "no initial pose" in out["reason"] and "pose" not in out
    # a mesh that does not load
    broken = tmp_path / "broken.ply"
    broken.write_text("ply\nthis is not a mesh\n")
    out, _, _ = run_query("q/q.jpg", ok_img, cam, Pose.identity(), broken, conf)
    assert out["status"] == "failed" and "broken.ply" in out["reason"]
    assert out["reason"] == f"mesh {broken} could not be used: not a PLY file (no 'ply ... end_header' header)"
    # an initial pose behind every surface: the camera looks away from the wall
    away = Pose.look_at([0, 0, 0], [0, 0, -10], up=(0, 1, 0))
    out, _, _ = run_query("q/away.jpg", ok_img, cam, away, small_mesh, conf)
    assert out["status"] == "failed" and "nothing rendered" in out["reason"], out["reason"]
    assert out["pose"] == out["initial_pose"]
    json.dumps(out)  # the record is JSON-serialisable as written


def test_refinement_on_a_textured_wall_recovers_the_pose(small_mesh):
    """A second, fully analytic case: the 'real' image is the wall rendered at the true pose, darkened
    and noisy; the loop starts 0.3 m / 2 deg away."""
    from refpose import features
    from refpose.render import make_renderer

    cam = make_camera("SIMPLE_RADIAL", 640, 480, [520, 320, 240, 0.02])
    truth = Pose.look_at([0.3, -0.2, 0.0], [0.0, 0.1, 6.0], up=(0, -1, 0))
    r = make_renderer("raycast", small_mesh)
    rgb, _ = r.render(cam, truth)
    rng = np.random.default_rng(5)
    real = np.clip(rgb.astype(np.float32) * 0.5 + rng.normal(0, 4, rgb.shape), 0, 255).astype(np.uint8)
    ref = Refiner(r, *features.make("xfeat"), RefineConf(renderer="raycast"))
    res = ref.refine(real, cam, perturb(truth, 0.3, 2.0, rng))
    assert res.status == "accepted", res.reason
    dpos, drot = pose_difference(res.pose, truth)
    assert dpos < 0.02 and drot < 0.1, (dpos, drot)


def test_pooled_selection_averages_the_lifted_points_of_each_real_keypoint():
    """``select: pooled``: two iterations lift each real keypoint to its true point plus and minus the same
    error; pooled, each keypoint sits at the mean (its true point) and the pose comes out exact, which
    neither iteration alone gives. The first iteration (lifted from the initial pose: garbage here) is left out."""
    from types import SimpleNamespace

    from refpose.cameras import COLMAP_FROM_OPENCV
    from refpose.refine.loop import Kept, RefineResult

    cam = make_camera("PINHOLE", 640, 480, [500, 500, 320, 240])
    truth = Pose.look_at([0.2, 0.1, 0.0], [0.0, 0.0, 8.0], up=(0, -1, 0))
    rng = np.random.default_rng(3)
    uv = rng.uniform([20, 20], [620, 460], (150, 2))
    z = rng.uniform(5, 12, 150)
    rays = np.c_[(uv - [320, 240]) / 500, np.ones(150)]
    X = truth.inverse().transform(rays * z[:, None])  # world points seen at uv
    real = SimpleNamespace(keypoints=(uv - COLMAP_FROM_OPENCV).astype(np.float32))
    err = rng.normal(0, 0.05, X.shape)
    ids = np.arange(150)
    pool = [(1, ids, X + rng.normal(0, 1.0, X.shape)), (2, ids, X + err), (3, ids[::-1], (X - err)[::-1])]
    conf = RefineConf(select="pooled")
    ref = Refiner(None, None, None, conf)
    kept = Kept(truth, uv, X + err, cam, {"iteration": 2, "effective_inliers": 40})
    res = RefineResult("failed", "", truth, truth)
    out = ref._pooled(kept, pool, real, cam, res)
    dpos, drot = pose_difference(out.pose, truth)
    assert dpos < 1e-4 and drot < 1e-3, (dpos, drot)
    assert res.pooled["used"] and res.pooled["iterations"] == [2, 3] and res.pooled["correspondences"] == 150
    assert len(out.points2D) == 150 and len(np.unique(out.points2D, axis=0)) == 150  # each keypoint once
    np.testing.assert_allclose(np.sort(out.points3D, axis=0), np.sort(X, axis=0), atol=1e-9)
    # one iteration alone is off by its lifting error
    alone = solve_pose(uv, X + err, cam, conf)[0]
    assert pose_difference(alone, truth)[0] > 10 * dpos


def test_pooled_selection_keeps_the_best_iteration_with_one_iteration_to_pool():
    from refpose.refine.loop import Kept, RefineResult

    cam = make_camera("PINHOLE", 64, 48, [50, 50, 32, 24])
    pose = Pose(np.array([1.0, 0, 0, 0]), np.zeros(3))
    kept = Kept(pose, np.zeros((0, 2)), np.zeros((0, 3)), cam, {"iteration": 1, "effective_inliers": 20})
    res = RefineResult("failed", "", pose, pose)
    out = Refiner(None, None, None, RefineConf(select="pooled"))._pooled(
        kept, [(1, np.arange(3), np.zeros((3, 3)))], None, cam, res
    )
    assert out is kept and res.pooled["used"] is False


# --- feature registry ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["xfeat", "xfeat+lighterglue", "sift", "aliked+lightglue", "disk+lightglue"])
def test_every_configuration_matches_an_image_with_a_shifted_copy(name):
    """Each configuration loads its weights from the installed packages (nothing downloads) and finds
    the right correspondences between a real photo and a shifted copy of it."""
    from skimage import data as skdata

    from refpose import features

    img = np.ascontiguousarray(skdata.astronaut()[:, :, :3])
    shifted = np.roll(img, (7, 11), axis=(0, 1))
    c = features.conf(name)
    c["extractor"]["max_keypoints"] = 1024
    c["extractor"]["resize_max"] = None
    e, m = features.make_extractor(c["extractor"]), features.make_matcher(c["matcher"])
    f0, f1 = e(img), e(shifted)
    mm = m(f0, f1)
    assert len(mm) >= 50, len(mm)
    d = f1.keypoints[mm[:, 1]] - f0.keypoints[mm[:, 0]]
    inside = (f0.keypoints[mm[:, 0]] > [20, 20]).all(1) & (f0.keypoints[mm[:, 0]] < [480, 480]).all(1)
    r = np.linalg.norm(d[inside] - [11, 7], axis=1)
    # XFeat's integer keypoints from 8 x 8 cells move by 1-2 px under a shift that is not a multiple of 8
    assert np.median(r) < 2.0 and (r < 3.0).mean() > 0.6, (name, np.median(r), (r < 3.0).mean())


def test_unknown_configuration_and_missing_d2net_weights_are_clear(tmp_path):
    from refpose import features
    from refpose.errors import ConfigError

    with pytest.raises(ValueError, match="unknown feature configuration 'superglue'"):
        features.make("superglue")
    with pytest.raises(ConfigError, match="refine.d2net_weights"):
        features.make("d2net")
    with pytest.raises(ConfigError, match="not found"):
        features.make("d2net", weights=str(tmp_path / "d2_tf.pth"))


def test_d2net_weights_are_checked_when_the_workflow_starts(tmp_path):
    """refpose.features.d2net.check_settings (rules/common.smk, after the config validation): D2-Net in
    refine.features, refine.fallback_features or baselines.learned_features (null: refine.features)
    without a weights file is a ConfigError naming the settings, before SfM and MVS run."""
    from refpose.errors import ConfigError
    from refpose.features.d2net import check_settings

    refine = {"features": "xfeat", "fallback_features": None, "d2net_weights": None}
    check_settings(refine, {"learned_features": None})  # no D2-Net: nothing to check
    cases = [
        ({"features": "d2net"}, {"learned_features": "xfeat"}, "refine.features is 'd2net'"),
        ({"fallback_features": "d2net"}, {"learned_features": None}, "refine.fallback_features is 'd2net'"),
        ({}, {"learned_features": "d2net"}, "baselines.learned_features is 'd2net'"),
        (
            {"features": "d2net"},
            {"learned_features": None},
            r"refine.features and baselines.learned_features \(null: refine.features\) are 'd2net'",
        ),
    ]
    for r, b, users in cases:
        with pytest.raises(ConfigError, match=rf"^refine.d2net_weights: D2-Net weights not set, but {users}\. "):
            check_settings({**refine, **r}, b)
    missing = str(tmp_path / "d2_tf.pth")
    with pytest.raises(
        ConfigError, match=rf"refine.d2net_weights: D2-Net weights file '{missing}' not found, but refine.features"
    ):
        check_settings({**refine, "features": "d2net", "d2net_weights": missing}, {"learned_features": None})
    (tmp_path / "d2_tf.pth").write_bytes(b"x")  # its content is checked when it is loaded
    check_settings({**refine, "features": "d2net", "d2net_weights": missing}, {"learned_features": None})


def test_d2net_architecture_and_detection_with_random_weights():
    import torch

    from refpose.features.d2net import D2NetExtractor, dense_network, detect, feature_to_image

    net = dense_network()
    with torch.inference_mode():
        out = net(torch.zeros(1, 3, 96, 128))
    assert out.shape == (1, 512, 23, 31)  # /4, then the stride-1 2x2 pooling
    assert sum(p.numel() for p in net.parameters()) == 7_635_264  # VGG16 conv1_1 ... conv4_3
    # detection on a planted map: two isolated peaks on different channels, one ridge (an edge) that the
    # edge test rejects, a peak that is not the channel maximum
    C, h, w = 8, 30, 40
    y, x = np.mgrid[0:h, 0:w]
    dense = np.zeros((C, h, w), np.float32)
    dense[2] = 5 * np.exp(-((y - 10.3) ** 2 + (x - 12.0) ** 2) / 4.0)
    dense[5] = 4 * np.exp(-((y - 20.0) ** 2 + (x - 30.4) ** 2) / 4.0)
    dense[6] = 3 * np.exp(-((y - 5.0) ** 2) / 2.0 - ((x - 33.0) ** 2) / 400.0)  # elongated: an edge
    dense[7] = 0.5 * np.exp(-((y - 10.0) ** 2 + (x - 12.0) ** 2) / 4.0)  # below channel 2 there
    pos, scores, _ = detect(torch.from_numpy(dense)[None])
    assert len(pos) == 2
    order = np.argsort(-scores)
    assert np.allclose(pos[order][0], [10.3, 12.0], atol=0.15) and np.allclose(pos[order][1], [20.0, 30.4], atol=0.15)
    assert np.allclose(feature_to_image([[0, 0], [1, 2]]), [[3.5, 3.5], [7.5, 11.5]])
    # the whole extractor with random weights: keypoints inside the image, unit descriptors
    e = D2NetExtractor(random_weights=True, resize_max=None, max_keypoints=200)
    f = e(np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8))
    assert 0 < len(f) <= 200 and f.descriptors.shape[1] == 512
    assert np.allclose(np.linalg.norm(f.descriptors, axis=1), 1, atol=1e-4)
    assert (f.keypoints >= 0).all() and (f.keypoints < [128, 96]).all()


def test_a_crafted_d2net_weights_file_is_never_executed(tmp_path, monkeypatch):
    """A user-given weights file is loaded weights-only, also where the environment asks torch for full
    unpickling: a pickle that would run code is refused with the setting's name, and the code never runs."""
    import os
    import pickle

    from refpose import features
    from refpose.errors import ConfigError

    marker = tmp_path / "ran"

    class Exploit:
        def __reduce__(self):
            return os.system, (f"touch {marker}",)

    bad = tmp_path / "d2_tf.pth"
    bad.write_bytes(pickle.dumps({"model": Exploit()}))
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    with pytest.raises(ConfigError, match="refine.d2net_weights: .*d2_tf.pth holds more than weights"):
        features.make("d2net", weights=str(bad))
    assert not marker.exists()
    # a real checkpoint layout (state dict under "model", training arguments as a Namespace) still loads
    import argparse

    import torch

    from refpose.features.d2net import dense_network, load_weights

    net = dense_network()
    good = tmp_path / "good.pth"
    torch.save(
        {
            "model": {f"dense_feature_extraction.model.{k}": v for k, v in net.state_dict().items()},
            "args": argparse.Namespace(lr=1e-3),
        },
        good,
    )
    load_weights(dense_network(), good)


def test_a_run_in_which_every_query_fails_is_an_error_naming_the_common_cause():
    from refpose.errors import RefposeError
    from refpose.refine import check_some_accepted

    def summary(*statuses):
        qs = {
            f"q{i}": {"status": s, "reason": "mesh results/x/mesh.ply could not be used: no faces" if s == "failed" else "ok"}
            for i, s in enumerate(statuses)
        }
        acc = sum(s == "accepted" for s in statuses)
        return {
            "n_queries": len(qs),
            "accepted": acc,
            "failed": statuses.count("failed"),
            "skipped": statuses.count("skipped"),
            "queries": qs,
        }

    check_some_accepted(summary("accepted", "failed"))
    check_some_accepted(summary())
    with pytest.raises(
        RefposeError, match=r"no query was accepted \(2 failed, 1 skipped\).*'mesh results/x/mesh.ply could not be used'"
    ):
        check_some_accepted(summary("failed", "failed", "skipped"))
