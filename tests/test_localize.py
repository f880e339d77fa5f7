"""One day photo localized against a fixed model (refpose.sfm.localize) on the tiny synthetic preset:
the extra day photos (not in the base model) against the ground truth, photos of nothing or of
something else, missing files, and the model's database left untouched."""

import hashlib
import shutil

import numpy as np
import pytest

from refpose import io
from refpose.errors import InputError
from refpose.poses import Pose, pose_difference
from refpose.sfm.localize import LocalizeConf, localize

# measured on synthtown tiny seed 1, extra/day/0001 and 0002 (given cameras): 0.43 / 1.15 mm and 0.022 / 0.026 deg;
# guessed camera (focal 768 -> 576.07 px, truth 576): 0.82 mm; vocabulary-tree candidates: 0.42 / 1.12 mm;
# db/0001 against the other 15: 0.20 mm. The mirrored photo gets 22 inliers of 136 (fails at 30), noise 0 matches.
MAX_POSITION_M = 0.02
MAX_ROTATION_DEG = 0.2


def _sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def model(tiny_dataset, tmp_path_factory):
    """The tiny preset's metric base model and its database, with a copy of images/ to which the tests
    add photos of their own."""
    import cv2

    from refpose.sfm.base import build_base

    tmp = tmp_path_factory.mktemp("localize")
    build_base(
        tiny_dataset / "images",
        tmp / "base",
        tmp / "work",
        {},
        db_list=tiny_dataset / "db_images.txt",
        cameras=io.read_cameras(tiny_dataset / "db_intrinsics.txt"),
        scale_reference=tiny_dataset / "scale_reference.txt",
        threads=2,
    )
    images = tmp / "images"
    shutil.copytree(tiny_dataset / "images", images)
    day = cv2.imread(str(images / "extra" / "day" / "0001.jpg"))
    (images / "other").mkdir()
    cv2.imwrite(str(images / "other" / "flipped.jpg"), day[:, ::-1])  # real texture, but a mirror world
    cv2.imwrite(str(images / "other" / "black.jpg"), np.zeros_like(day))
    cv2.imwrite(str(images / "other" / "noise.jpg"), np.random.default_rng(0).integers(0, 255, day.shape, dtype=np.uint8))
    (images / "other" / "corrupt.jpg").write_bytes(b"not a jpeg at all")
    return {
        "root": tiny_dataset,
        "base": tmp / "base",
        "db": tmp / "work" / "database.db",
        "images": images,
        "cameras": io.read_cameras(tiny_dataset / "db_intrinsics.txt"),
        "gt": io.read_poses(tiny_dataset / "ground_truth" / "poses.txt"),
    }


def _run(model, name, camera="given", **conf):
    cam = model["cameras"].get(name) if camera == "given" else camera
    return localize(model["base"], model["db"], model["images"], name, cam, LocalizeConf(**conf))


def _error(model, rec, name):
    return pose_difference(Pose.from_record(rec["pose"]), model["gt"][name])


def test_extra_day_photos_localize_against_the_base_model(model):
    import pycolmap

    base = {im.name for im in pycolmap.Reconstruction(str(model["base"])).images.values()}
    extra = io.read_image_list(model["root"] / "extra_day_images.txt")
    assert extra and not set(extra) & base  # localized against a model they are not part of
    for name in extra:
        rec = _run(model, name)
        assert rec["status"] == "localized", rec["reason"]
        assert rec["num_inliers"] >= 30 and rec["num_correspondences"] >= rec["num_inliers"]
        assert rec["candidates"] and set(rec["candidates"]) <= base
        assert rec["camera_source"] == "given, fixed"
        dpos, drot = _error(model, rec, name)
        assert dpos < MAX_POSITION_M and drot < MAX_ROTATION_DEG, (name, dpos, drot)


def test_guessed_camera_is_refined(model):
    """Without intrinsics: COLMAP's guess (focal 1.2 × 640 = 768 px, the truth is 576) is estimated and refined."""
    name = "extra/day/0001.jpg"
    rec = _run(model, name, camera=None)
    assert rec["status"] == "localized", rec["reason"]
    assert "1.2 × max(width, height)" in rec["camera_source"]
    focal = float(rec["camera"].split()[3])
    assert abs(focal - model["cameras"][name].focal_length) < 0.01 * focal
    assert _error(model, rec, name)[0] < MAX_POSITION_M


def test_vocabulary_tree_candidates(model):
    """Above exhaustive_max_images the candidates come from a vocabulary tree, then covisibility."""
    name = "extra/day/0002.jpg"
    rec = _run(model, name, exhaustive_max_images=4, num_candidates=5, num_covisible=3)
    assert rec["status"] == "localized", rec["reason"]
    assert rec["retrieval"].startswith("vocabulary tree") and len(rec["candidates"]) == 8
    dpos, drot = _error(model, rec, name)
    assert dpos < MAX_POSITION_M and drot < MAX_ROTATION_DEG


def test_a_model_image_is_not_matched_against_itself(model):
    rec = _run(model, "db/0001.jpg")
    assert rec["status"] == "localized" and "db/0001.jpg" not in rec["candidates"]
    assert _error(model, rec, "db/0001.jpg")[0] < MAX_POSITION_M


@pytest.mark.parametrize(
    "name, reason",
    [
        ("other/flipped.jpg", r"^\d+ (inliers among \d+ 2D-3D matches \(needs at least 30\)|2D-3D matches, needs at least 30)$"),
        ("other/noise.jpg", r"^\d+ 2D-3D matches, needs at least 30$"),
        ("other/black.jpg", r"^no SIFT features in the photo"),
        ("other/corrupt.jpg", r"^unreadable image: COLMAP could not read"),
        ("other/missing.jpg", r"^no image file .*other/missing\.jpg$"),
    ],
)
def test_bad_photos_fail_with_a_reason(model, name, reason):
    import re

    rec = _run(model, name, camera=None)
    assert rec["status"] == "failed" and re.match(reason, rec["reason"]), rec["reason"]
    assert rec["seconds"] >= 0 and rec["name"] == name


def test_database_is_left_untouched(model):
    before = _sha256(model["db"])
    listing = sorted(p.name for p in model["db"].parent.iterdir())
    _run(model, "extra/day/0002.jpg")
    _run(model, "other/black.jpg")
    assert _sha256(model["db"]) == before
    assert sorted(p.name for p in model["db"].parent.iterdir()) == listing


def test_missing_model_or_database_is_an_error(model, tmp_path):
    with pytest.raises(InputError, match="feature database is missing") as e:
        localize(model["base"], tmp_path / "nope.db", model["images"], "extra/day/0001.jpg", None)
    assert e.value.path == str(tmp_path / "nope.db") and not (tmp_path / "nope.db").exists()
    (tmp_path / "bad.db").write_bytes(b"not a database")
    with pytest.raises(InputError, match="not a readable COLMAP database"):
        localize(model["base"], tmp_path / "bad.db", model["images"], "extra/day/0001.jpg", None)
    from refpose.sfm import features

    features.extract(tmp_path / "other.db", model["images"], ["db/0001.jpg"])  # not the model's database
    with pytest.raises(InputError, match=r"registered image 'db/\d{4}\.jpg' of the model has no features in the database"):
        localize(model["base"], tmp_path / "other.db", model["images"], "extra/day/0001.jpg", None)
    with pytest.raises(InputError, match="not a readable COLMAP model"):
        localize(tmp_path, model["db"], model["images"], "extra/day/0001.jpg", None)


def test_one_3d_point_per_photo_keypoint():
    """The same 3D point reached through two images counts once; a keypoint matched to different 3D points
    keeps the one most images vote for."""
    from refpose.sfm.localize import correspondences

    model = {"a": np.array([7, 8, 0]), "b": np.array([7, 9]), "c": np.array([5, 9])}
    # photo keypoint 0 -> 3D point 7 through a and b; keypoint 1 -> 8 (a), 9 (b), 9 (c); keypoint 2 -> nothing
    matches = {"a": np.array([[0, 0], [1, 1], [2, 2]]), "b": np.array([[0, 0], [1, 1]]), "c": np.array([[1, 1]])}
    kp, p3d = correspondences(matches, model)
    assert kp.tolist() == [0, 1] and p3d.tolist() == [7, 9]


def test_conf_from_workflow_settings():
    conf = LocalizeConf.from_sfm({"max_num_features": 1000, "exhaustive_max_images": 40}, threads=3)
    assert conf.sift.max_num_features == 1000 and conf.sift.num_threads == 3 and conf.exhaustive_max_images == 40
    assert conf.num_candidates == 20 and conf.min_inliers == 30
