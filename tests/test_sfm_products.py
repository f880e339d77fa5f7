"""The reference model, the initial poses and the SfM ground-truth evaluation, on synthetic COLMAP
reconstructions (pycolmap.synthesize_dataset) and hand-made datasets."""

import numpy as np
import pycolmap
import pytest

from refpose import io
from refpose.gt import sfm as gt_sfm
from refpose.initial import collect, initial_pose
from refpose.poses import Pose, image_pose, perturb
from refpose.sfm import reference


@pytest.fixture()
def rec():
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs, o.num_frames_per_rig, o.num_points3D, o.track_length = 1, 8, 300, 3
    return pycolmap.synthesize_dataset(o)


def test_reference_subset_keeps_poses_and_cuts_tracks(rec):
    names = sorted(im.name for im in rec.images.values())
    keep = set(names[:5])
    kept_ids = {im.image_id for im in rec.images.values() if im.name in keep}
    # independent count: points seen at least twice in the kept images, and their observations
    obs = [sum(e.image_id in kept_ids for e in p.track.elements) for p in rec.points3D.values()]
    want_points = sum(o >= 2 for o in obs)
    want_obs = sum(o for o in obs if o >= 2)
    sub = reference.subset(rec, keep)
    assert {im.name for im in sub.images.values()} == keep
    assert sub.num_points3D() == want_points and sub.compute_num_observations() == want_obs
    assert 0 < want_points < rec.num_points3D()
    assert reference.max_pose_difference(rec, sub, keep) == 0.0
    for im in sub.images.values():
        assert np.array_equal(im.cam_from_world().matrix(), rec.images[im.image_id].cam_from_world().matrix())
        for p2 in im.points2D:  # every remaining observation still reprojects exactly
            if p2.has_point3D():
                X = sub.points3D[p2.point3D_id].xyz
                uv = sub.cameras[im.camera_id].img_from_cam(im.cam_from_world() * X)
                assert np.allclose(uv, p2.xy, atol=1e-6)
    # written and read back, bit for bit
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        sub.write_binary(d)
        back = pycolmap.Reconstruction(d)
    assert reference.max_pose_difference(sub, back, keep) == 0.0


CAMERA = {"model": "SIMPLE_PINHOLE", "width": 640, "height": 480, "params": [500.0, 320.0, 240.0]}


def _specs(pairs, given):
    day = dict(pairs)
    return [
        {
            "name": f"query/{i}.jpg",
            "camera": CAMERA,
            "day": day.get(f"query/{i}.jpg"),
            "given": given[f"query/{i}.jpg"].to_record(center=False) if f"query/{i}.jpg" in given else None,
        }
        for i in range(4)
    ]


def test_initial_pose_precedence_and_skips(rec):
    names = sorted(im.name for im in rec.images.values())
    rec.deregister_frame(rec.find_image_with_name(names[3]).frame_id)  # a day photo that did not register
    given = Pose.look_at([1, 2, 3], [0, 0, 0])
    pairs = [("query/0.jpg", names[0]), ("query/1.jpg", names[1]), ("query/2.jpg", names[3])]
    specs = _specs(pairs, {"query/1.jpg": given})
    poses, rep = collect([initial_pose(s, rec, prefer="given") for s in specs], "given")
    day0 = image_pose(rec.find_image_with_name(names[0]))
    assert np.array_equal(poses["query/0.jpg"].q, day0.q) and np.array_equal(poses["query/0.jpg"].t, day0.t)
    assert np.array_equal(poses["query/1.jpg"].q, given.q) and rep["source"]["query/1.jpg"] == "given"
    assert "not registered" in rep["skipped"]["query/2.jpg"] and names[3] in rep["skipped"]["query/2.jpg"]
    assert "no initial pose" in rep["skipped"]["query/3.jpg"]
    assert rep["with_initial_pose"] == 2 and set(poses) == {"query/0.jpg", "query/1.jpg"}
    poses, rep = collect([initial_pose(s, rec, prefer="day_photo") for s in specs], "day_photo")
    assert rep["source"]["query/1.jpg"] == f"day_photo:{names[1]}"
    with pytest.raises(ValueError):
        initial_pose(specs[0], rec, prefer="best")


def test_initial_pose_from_a_localized_day_photo(rec):
    """A day photo outside the model: its localization record gives the pose, or the reason it failed."""
    pose = Pose.look_at([4, 0, 1], [0, 5, 1])
    spec = _specs([("query/0.jpg", "extra/new.jpg")], {})[0]
    r = initial_pose(spec, rec, {"status": "localized", "pose": pose.to_record(), "reason": "120 inliers"})
    assert r["status"] == "ok" and r["source"] == "day_photo:extra/new.jpg" and "localized" in r["reason"]
    assert r["localized"] and collect([r], "given")[1]["from_localized_day_photo"] == 1
    assert np.allclose(Pose.from_record(r["pose"]).center, pose.center)
    r = initial_pose(spec, rec, {"status": "failed", "pose": None, "reason": "12 2D-3D matches, needs 20"})
    assert r["status"] == "skipped" and r["pose"] is None and "12 2D-3D matches" in r["reason"]


def test_gt_sfm_errors_match_known_perturbations(rec, tmp_path):
    """Errors reported against known offsets: the truth is the reconstruction's poses moved by exactly
    d metres and a degrees per image."""
    rng = np.random.default_rng(0)
    names = sorted(im.name for im in rec.images.values())
    est = {n: image_pose(rec.find_image_with_name(n)) for n in names}
    offs = {n: (0.01 * (i + 1), 0.1 * (i + 1)) for i, n in enumerate(names)}
    truth = {n: perturb(est[n], *offs[n], rng) for n in names}
    qtruth = {f"query/{i}.jpg": Pose.look_at([i, 0, 1], [0, 5, 1]) for i in range(4)}
    initial = {q: perturb(p, 0.4, 2.0, rng) for q, p in list(qtruth.items())[:3]}  # one query without
    io.write_poses(tmp_path / "poses.txt", {**truth, **qtruth})  # through the file, as the rule reads it
    rep = gt_sfm.evaluate(
        io.read_poses(tmp_path / "poses.txt"), rec, initial, db=names[:6], extra=names[6:], sequences=[], queries=list(qtruth)
    )
    db_pos = [offs[n][0] for n in names[:6]]
    assert rep["db_registered_fraction"] == 1.0
    assert rep["db_position_error_median_m"] == pytest.approx(np.median(db_pos), abs=1e-9)
    assert rep["db_position_error_p90_m"] == pytest.approx(np.percentile(db_pos, 90), abs=1e-9)
    assert rep["db_rotation_error_median_deg"] == pytest.approx(np.median([offs[n][1] for n in names[:6]]), abs=1e-6)
    assert rep["extra_position_error_median_m"] == pytest.approx(np.median([offs[n][0] for n in names[6:]]), abs=1e-9)
    assert rep["initial_with_pose"] == 3 and rep["initial_position_error_median_m"] == pytest.approx(0.4, abs=1e-9)
    assert rep["initial_rotation_error_median_deg"] == pytest.approx(2.0, abs=1e-6)
    assert rep["initial_within_0.5m_5deg"] == pytest.approx(3 / 4)  # the query without a pose counts as a failure


def test_feature_extraction_refuses_an_empty_name_list(tmp_path):
    """pycolmap reads no names as "every image in the folder": the night queries would enter the model."""
    from refpose.errors import InputError
    from refpose.sfm import features

    (tmp_path / "images").mkdir()
    with pytest.raises(InputError, match="no image names"):
        features.extract(tmp_path / "database.db", tmp_path / "images", [])
    assert not (tmp_path / "database.db").exists()


def _move_centre(rec, name, d):
    """Move image ``name``'s camera centre by ``d`` (world metres), its rotation kept."""
    im = rec.find_image_with_name(name)
    frame = rec.frames[im.frame_id]
    R, t = frame.rig_from_world.rotation, frame.rig_from_world.translation
    frame.rig_from_world = pycolmap.Rigid3d(R, t - R.matrix() @ np.asarray(d, float))


def test_realign_to_base_undoes_a_known_similarity(rec):
    """An extension whose base frames were adjusted is mapped back onto the base model's centres: a known
    similarity (scale 1.7, a rotation, a shift) is undone exactly, and the one image moved by 3 cm on top
    of it is reported as moved by 3 cm (an outlier at a 1 cm threshold, so the fit is the others')."""
    import copy

    from refpose.sfm.align import realign_to_base

    base = copy.deepcopy(rec)
    ext = copy.deepcopy(rec)
    names = sorted(im.name for im in rec.images.values())
    _move_centre(ext, names[3], [0.0, 0.03, 0.0])
    ext.transform(pycolmap.Sim3d(1.7, pycolmap.Rotation3d(np.array([0.1, -0.3, 0.2])), np.array([5.0, -2.0, 1.0])))
    rep = realign_to_base(ext, base, max_error=0.01)
    assert rep["scale"] == pytest.approx(1 / 1.7, rel=1e-9)
    assert rep["outliers"] == [names[3]] and rep["inliers"] == len(names) - 1
    for n in names:
        moved = np.linalg.norm(ext.find_image_with_name(n).projection_center() - base.find_image_with_name(n).projection_center())
        assert moved == pytest.approx(0.03 if n == names[3] else 0.0, abs=1e-9), n
    assert rep["residual_max_m"] == pytest.approx(0.03, abs=1e-9)


def test_reference_checks_held_database_poses_and_reports_adjusted_ones(rec, tmp_path):
    """sfm_reference: where the extension held the base frames, a database pose that moved is an error;
    where it adjusted them, the reference takes the extended model's poses and reports how far the
    centres moved (2 cm for one image, by construction)."""
    import copy

    from refpose.errors import RefposeError

    names = sorted(im.name for im in rec.images.values())
    ext = copy.deepcopy(rec)
    _move_centre(ext, names[1], [0.02, 0.0, 0.0])
    (tmp_path / "base").mkdir()
    (tmp_path / "ext").mkdir()
    rec.write(str(tmp_path / "base"))
    ext.write(str(tmp_path / "ext"))
    args = (tmp_path / "base", tmp_path / "ext", tmp_path / "ref", tmp_path / "stats.json")
    with pytest.raises(RefposeError, match="must keep them fixed"):
        reference.write_reference(*args, db=names[:5], base_poses="fixed")
    stats = reference.write_reference(*args, db=names[:5], base_poses="adjusted")
    assert stats["reference"]["db_poses"] == "adjusted"
    assert stats["reference"]["db_centre_shift_from_base_max_m"] == pytest.approx(0.02, abs=1e-9)
    assert stats["reference"]["db_centre_shift_from_base_median_m"] == pytest.approx(0.0, abs=1e-9)
    ref = pycolmap.Reconstruction(str(tmp_path / "ref"))
    assert reference.max_pose_difference(ext, ref, set(names[:5])) == 0.0
