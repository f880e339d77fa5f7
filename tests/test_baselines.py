"""The registration baselines (refpose.baselines): the registration and its acceptance against a known
pose, the choice of model images on hand-made models (which, in which order, ties), the epipolar filter
and the re-triangulation with known poses against known 3D points, bad input of one query, and the
comparisons with the refined poses and the truth."""

import numpy as np
import pycolmap
import pytest

from refpose.baselines import BaselineConf, acceptance, select
from refpose.baselines.register import failed_record, register, run_query
from refpose.cameras import make_camera
from refpose.errors import ConfigError
from refpose.poses import Pose, axis_angle_to_rotmat, pose_difference

CAM = make_camera("PINHOLE", 800, 600, [600, 600, 400, 300])


def _pose(center, yaw_deg=0.0):
    """A camera at ``center`` looking along +y (world z up), turned by ``yaw_deg`` about the vertical."""
    look = axis_angle_to_rotmat([0, 0, 1], np.radians(yaw_deg)) @ np.array([0.0, 1.0, 0.0])
    return Pose.look_at(np.asarray(center, float), np.asarray(center, float) + look)


def _scene(rng, n=400):
    """Points on a wall 8-12 m in front of a camera at the origin looking along +y."""
    return np.c_[rng.uniform(-6, 6, n), rng.uniform(8, 12, n), rng.uniform(-4, 4, n)]


def _project(pose, X):
    return np.asarray(CAM.img_from_cam(pose.transform(X)))


def test_register_recovers_a_known_pose_with_noise_and_outliers():
    rng = np.random.default_rng(0)
    truth = _pose([0.3, -0.2, 1.6], yaw_deg=4.0)
    X = _scene(rng)
    uv = _project(truth, X) + rng.normal(0, 0.5, (len(X), 2))
    bad = rng.random(len(X)) < 0.3  # 30 % outliers: anywhere in the image
    uv[bad] = rng.uniform([0, 0], [800, 600], (bad.sum(), 2))
    rec = register(uv, X, CAM, acceptance({}))
    assert rec["status"] == "registered", rec["reason"]
    dp, dr = pose_difference(Pose.from_record(rec["pose"]), truth)
    assert dp < 0.02 and dr < 0.05
    # the inliers are (about) the true correspondences; an outlier may land near its point's projection
    assert abs(rec["num_inliers"] - int((~bad).sum())) <= 0.03 * len(X)
    assert rec["num_correspondences"] == len(X) and rec["num_effective_inliers"] > 10
    assert rec["mean_reprojection_error_px"] < 1.5


def test_register_accepts_by_effective_inliers_like_the_refinement():
    """Many exact correspondences crowded into a few 50 px cells: a pose, but not accepted."""
    rng = np.random.default_rng(1)
    truth = _pose([0, 0, 1.6])
    X = _scene(rng, 2000)
    uv = _project(truth, X)
    keep = ((uv[:, 0] // 50) % 8 == 0) & ((uv[:, 1] // 50) % 6 == 0)  # a handful of cells
    cells = len(np.unique(np.floor(uv[keep] / 50), axis=0))
    assert 4 <= cells <= 10 and keep.sum() >= 20
    rec = register(uv[keep], X[keep], CAM, acceptance({}))
    assert rec["status"] == "failed" and rec["num_effective_inliers"] == cells
    assert f"{cells} effective inliers (needs > 10)" in rec["reason"]
    assert rec["pose"] is None
    rec = register(uv[keep], X[keep], CAM, acceptance({"min_effective_inliers": cells - 1}))
    assert rec["status"] == "registered"
    few = register(uv[:3], X[:3], CAM, acceptance({}))
    assert few["status"] == "failed" and "needs at least 6" in few["reason"]


# --- the choice of model images ------------------------------------------------------------------


def _model(tracks: dict[int, list[str]], names, poses=None):
    """A reconstruction with images ``names`` (PINHOLE CAM; poses: {name: Pose}, default identity)
    and one 3D point per entry of ``tracks`` ({point: [image names observing it]}) at (0, point, 10)."""
    rec = pycolmap.Reconstruction()
    cam = make_camera("PINHOLE", 800, 600, [600, 600, 400, 300], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    obs = {n: [] for n in names}
    for pid, ims in tracks.items():
        for n in ims:
            obs[n].append(pid)
    ids = {}
    for i, n in enumerate(names, 1):
        pts = pycolmap.Point2DList([pycolmap.Point2D(np.array([10.0 + k, 10.0])) for k in range(len(obs[n]))])
        pose = (poses or {}).get(n, Pose.identity())
        rec.add_image_with_trivial_frame(pycolmap.Image(name=n, points2D=pts, camera_id=1, image_id=i), pose.to_rigid3d())
        ids[n] = i
    for pid, ims in tracks.items():
        els = [pycolmap.TrackElement(ids[n], obs[n].index(pid)) for n in ims]
        rec.add_point3D(np.array([0.0, float(pid), 10.0]), pycolmap.Track(els), np.zeros(3, np.uint8))
    return rec


def test_covisible_images_ranked_by_shared_points_ties_by_name():
    # day shares 3 points with b, 2 with c, 2 with a2 (a tie with c: by name, a2 first), 1 with d, none with e
    tracks = {
        1: ["day", "b", "c"],
        2: ["day", "b", "a2"],
        3: ["day", "b", "c", "a2"],
        4: ["day", "d"],
        5: ["b", "c", "e"],  # not seen by day: counts for nothing
        6: ["c", "e"],
    }
    rec = _model(tracks, ["day", "e", "d", "c", "b", "a2"])
    assert select.covisible(rec, "day", 3) == ["b", "a2", "c"]
    assert select.covisible(rec, "day", 20) == ["b", "a2", "c", "d"]  # never an image sharing nothing, never itself
    assert select.covisible(rec, "day", 2, allowed={"c", "d", "e"}) == ["c", "d"]
    names, how = select.candidates(rec, "day", CAM, None, 2)
    assert names == ["day", "b", "a2"] and "day photo day" in how
    with pytest.raises(ValueError, match="not registered"):
        select.covisible(rec, "nope", 3)


def test_images_seeing_most_points_in_the_view_of_the_initial_pose():
    # points at (0, pid, 10): in front of an identity camera (z = 10), projecting to (400, 300 + 60 pid)
    # pid 1..4 inside (v < 600), pid 5 and 6 outside the image (v = 600, 660)
    tracks = {1: ["a", "b"], 2: ["a", "b"], 3: ["b", "c"], 4: ["c"], 5: ["d", "c"], 6: ["d"]}
    rec = _model(tracks, ["a", "b", "c", "d"])
    names, n = select.in_view(rec, CAM, Pose.identity(), 2)
    assert n == 4 and names == ["b", "a"]  # b: 3, a: 2, c: 2 (tie with a: by name), d: 0 in view
    names, n = select.in_view(rec, CAM, Pose.identity(), 5)
    assert names == ["b", "a", "c"]
    behind = Pose.from_Rt(np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # looking the other way: nothing in view
    assert select.in_view(rec, CAM, behind, 5) == ([], 0)
    names, how = select.candidates(rec, "photo_not_in_model", CAM, Pose.identity(), 2)
    assert names == ["b", "a"] and "not in the model" in how
    assert select.candidates(rec, None, CAM, None, 2)[0] == []


# --- the learned re-triangulation ------------------------------------------------------------------


def test_epipolar_filter_against_projections():
    from refpose.baselines.learned import epipolar_inliers

    rng = np.random.default_rng(2)
    pa, pb = _pose([0, 0, 1.6]), _pose([1.5, 0.3, 1.6], yaw_deg=-8)
    X = _scene(rng, 200)
    ua, ub = _project(pa, X), _project(pb, X)
    assert epipolar_inliers(CAM, pa, CAM, pb, ua, ub, 1.0).all()
    # move b's points 3 px along the epipolar line (consistent) or across it (not)
    rel = pb @ pa.inverse()
    e = np.asarray(CAM.img_from_cam(rel.t[None] if rel.t[2] > 0 else -rel.t[None]))[0]  # epipole in b
    along = (ub - e) / np.linalg.norm(ub - e, axis=1, keepdims=True)
    across = along[:, ::-1] * [1, -1]
    assert epipolar_inliers(CAM, pa, CAM, pb, ua, ub + 3 * along, 1.0).mean() > 0.95
    assert not epipolar_inliers(CAM, pa, CAM, pb, ua, ub + 3 * across, 2.0).any()
    assert epipolar_inliers(CAM, pa, CAM, pb, ua, ub + 3 * across, 4.0).all()


class _ExactFeatures:
    """A stand-in extractor/matcher pair: each image's "features" are the exact projections of known 3D
    points (OpenCV pixels), with the point's id as descriptor; the image is told by its first pixel."""

    def __init__(self, X, poses):
        self.X, self.poses = X, poses

    def extract(self, rgb):
        from refpose.features import Features

        pose = self.poses[int(rgb[0, 0, 0])]
        uv = _project(pose, self.X)
        ok = (uv[:, 0] > 0) & (uv[:, 1] > 0) & (uv[:, 0] < 799) & (uv[:, 1] < 599)
        ids = np.flatnonzero(ok)
        return Features(
            (uv[ok] - 0.5).astype(np.float32), ids[:, None].astype(np.float32), np.ones(len(ids), np.float32), (800, 600)
        )

    def match(self, f0, f1):
        a, b = f0.descriptors[:, 0].astype(int), f1.descriptors[:, 0].astype(int)
        common, i0, i1 = np.intersect1d(a, b, return_indices=True)
        return np.stack([i0, i1], 1)


def test_retriangulation_with_known_poses_finds_the_true_points(tmp_path, monkeypatch):
    """Exact features of known 3D points on images at known poses: the re-triangulated points are those
    points (the COLMAP / OpenCV pixel conventions, the database and the epipolar filter all agree), and
    the poses stay exactly as given."""
    import refpose.baselines.learned as learned
    from refpose import io
    from refpose.sfm import mapping

    rng = np.random.default_rng(3)
    X = _scene(rng, 300)
    poses = [_pose([x, 0.0, 1.6], yaw_deg=y) for x, y in ((-2, 3), (-1, -2), (0, 0), (1, 2), (2, -3))]
    names = [f"db/{i}.png" for i in range(len(poses))]
    # the input model: the same images and poses, covisible through a few shared points
    tracks = {k: names for k in range(1, 4)}
    rec = _model(tracks, names, dict(zip(names, poses)))
    mapping.write_model(rec, tmp_path / "model")
    (tmp_path / "images" / "db").mkdir(parents=True)
    for i, n in enumerate(names):
        io.write_image(tmp_path / "images" / n, np.full((600, 800, 3), i, np.uint8))
    fake = _ExactFeatures(X, poses)
    monkeypatch.setattr(learned, "make_features", lambda name, w=None: (fake.extract, fake.match))
    rep = learned.triangulate(
        tmp_path / "model",
        tmp_path / "images",
        tmp_path / "out",
        tmp_path / "features.npz",
        tmp_path / "work",
        BaselineConf(triangulation_pairs=2),
    )
    tri = pycolmap.Reconstruction(str(tmp_path / "out"))
    assert rep["matches_on_epipolar_lines"] == rep["matches"] > 0
    assert tri.num_points3D() > 0.8 * len(X)  # those seen in both images of a matched pair
    tree = np.array([p.xyz for p in tri.points3D.values()])
    nearest = np.min(np.linalg.norm(tree[:, None] - X[None], axis=2), axis=1)
    assert nearest.max() < 1e-3
    for im in tri.images.values():
        assert pose_difference(Pose.from_rigid3d(im.cam_from_world()), poses[names.index(im.name)]) == pytest.approx(
            (0, 0), abs=1e-9
        )
    # the stored features are those of the model's keypoints, in order
    feats = learned.load_features(tmp_path / "features.npz", names[:2])
    im0 = tri.find_image_with_name(names[0])
    assert len(feats[names[0]]) == len(im0.points2D)
    assert np.allclose(feats[names[0]].keypoints + 0.5, np.array([p.xy for p in im0.points2D]), atol=1e-4)


def test_d2net_without_weights_names_the_settings(tmp_path):
    from refpose.baselines.learned import make_features

    with pytest.raises(ConfigError, match="baselines.learned_features is 'd2net'.*refine.d2net_weights.*not set"):
        make_features("d2net", None)
    with pytest.raises(ConfigError, match="does not exist"):
        make_features("d2net", str(tmp_path / "d2_tf.pth"))
    with pytest.raises(ConfigError, match="unknown feature configuration 'd3net'"):
        make_features("d3net")


# --- one query: failure is a result ------------------------------------------------------------------


class _Source:
    method, features, offset = "fake", "exact", 0.0

    def __init__(self, rec, X, image=None):
        self.rec, self.X, self.image = rec, X, image

    def query_features(self, images, name, camera):
        return self.image if self.image is not None else "no image file images/" + name

    def model_features(self, names):
        return {}

    def match(self, f0, f1):
        return np.zeros((0, 2), np.int64)


def _initial(**kw):
    cam = {"model": "PINHOLE", "width": 800, "height": 600, "params": [600, 600, 400, 300]}
    return {"query": "query/night/0001.jpg", "camera": cam, "day": None, "pose": None, **kw}


def test_a_query_that_cannot_be_registered_is_a_failed_record():
    rec = _model({1: ["a", "b"]}, ["a", "b"])
    src = _Source(rec, None)
    conf, accept = BaselineConf(), acceptance({})
    out = run_query(src, _initial(day="extra/day/0001.jpg"), "images", rec, conf, accept)  # day photo unregistered, no pose
    assert out["status"] == "failed" and "not in the model and no initial pose" in out["reason"]
    out = run_query(src, _initial(pose=Pose.identity().to_record()), "images", rec, conf, accept)
    assert out["status"] == "failed" and "no image file" in out["reason"]
    far = Pose.from_Rt(np.eye(3), [0, 0, -1000.0])  # everything behind the camera: no model points in view
    out = run_query(src, _initial(pose=far.to_record()), "images", rec, conf, accept)
    assert out["status"] == "failed" and "no model images to match against" in out["reason"] and "0 model points" in out["reason"]
    out = run_query(
        src, _initial(camera={"model": "PINHOLE", "width": 800, "height": 600, "params": [1]}), "images", rec, conf, accept
    )
    assert out["status"] == "failed" and "queries_with_intrinsics" in out["reason"]
    assert all(k in out for k in ("num_matches", "num_correspondences", "num_inliers", "num_effective_inliers", "seconds"))
    # a batch job's record of a query whose job raised has a record's fields (rule baseline_batch)
    failed = failed_record(src, "night/q.jpg", "error in the batch job: OSError: x")
    assert set(failed) | {"seconds"} == set(out) and failed["status"] == "failed" and failed["pose"] is None


# --- comparisons --------------------------------------------------------------------------------------


def _summaries():
    truth = {f"q{i}": _pose([i, 0, 1.6]) for i in range(4)}
    moved = {q: Pose.from_center(p.R, p.center + [0.1, 0, 0]) for q, p in truth.items()}
    refine = {
        "queries": {
            "q0": {"status": "accepted", "pose": truth["q0"].to_record(), "initial_pose": moved["q0"].to_record()},
            "q1": {"status": "accepted", "pose": truth["q1"].to_record(), "initial_pose": moved["q1"].to_record()},
            "q2": {"status": "failed", "pose": moved["q2"].to_record(), "initial_pose": moved["q2"].to_record()},
            "q3": {"status": "skipped", "pose": None, "initial_pose": None},
        }
    }
    sift = {"queries": {q: {"status": "registered", "pose": moved[q].to_record()} for q in ("q0", "q2")}}
    sift["queries"]["q1"] = {"status": "failed", "pose": None}
    learned = {"queries": {q: {"status": "registered", "pose": truth[q].to_record()} for q in truth}}
    return refine, {"sift": sift, "learned": learned}, truth


def test_differences_per_query():
    from refpose.baselines import compare

    refine, baselines, _ = _summaries()
    t = compare.differences(refine, baselines).set_index("query")
    assert t.loc["q0", "sift_position_m"] == pytest.approx(0.1) and t.loc["q0", "learned_position_m"] == pytest.approx(0)
    assert t.loc["q0", "initial_position_m"] == pytest.approx(0.1)
    assert np.isnan(t.loc["q1", "sift_position_m"]) and t.loc["q1", "sift_status"] == "failed"
    assert np.isnan(t.loc["q3", "learned_position_m"]) and t.loc["q3", "initial_status"] == "none"
    s = compare.summary(compare.differences(refine, baselines))
    assert s["n_accepted"] == 2 and s["sift"]["n_with_pose"] == 1 and s["sift"]["within_0.25m_2deg"] == 0.5
    c = compare.curves(compare.differences(refine, baselines))
    assert len(c["refined vs sift"][0]) == 2


def test_ground_truth_evaluation_of_the_baselines():
    from refpose.gt.baselines import evaluate

    refine, baselines, truth = _summaries()
    rep = evaluate(refine, baselines, truth)
    m = rep["methods"]
    assert m["refined"]["registered"] == 2 and m["refined"]["within_0.25m_2deg"] == 0.5  # q2 failed: not counted
    assert m["sift"]["registered_fraction"] == 0.5 and m["sift"]["position_error_median_m"] == pytest.approx(0.1)
    assert m["sift"]["within_0.25m_2deg"] == 0.5 and m["learned"]["within_0.25m_2deg"] == 1.0
    assert rep["refined_beats"]["sift"]["position_error_median_m"] is True
    assert rep["refined_beats"]["learned"]["within_0.25m_2deg"] is False
    common = rep["on_the_baselines_queries"]["sift"]  # q0 only: q2's refinement failed
    assert common["n"] == 1 and common["sift_position_error_median_m"] == pytest.approx(0.1)
    assert common["refined_position_error_median_m"] == pytest.approx(0)
