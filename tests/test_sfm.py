"""Base SfM with pycolmap on the tiny synthetic preset and on real photos."""

import os
from pathlib import Path

import numpy as np
import pytest

from refpose import io
from refpose.poses import Pose, pose_difference
from refpose.sfm import align, features, mapping, matching

# the project's shared folder sits beside the checkout (as in CI); REFPOSE_SHARED overrides
SHARED = Path(os.environ.get("REFPOSE_SHARED", Path(__file__).resolve().parents[2] / "shared"))
SACRE_COEUR = SHARED / "data" / "sacre_coeur" / "images"


def build(images, names, cameras, tmp):
    features.extract(tmp / "db.db", images, names, cameras)
    matching.match_exhaustive(tmp / "db.db")
    return mapping.incremental(tmp / "db.db", images, tmp / "sparse")


def test_tiny_base_model_is_metric_after_alignment(tiny_dataset, tmp_path):
    names = io.read_image_list(tiny_dataset / "db_images.txt")
    cams = io.read_cameras(tiny_dataset / "db_intrinsics.txt")
    rec, sizes = build(tiny_dataset / "images", names, cams, tmp_path)
    assert len(mapping.registered_names(rec)) >= 0.9 * len(names)
    report = align.align_to_centres(rec, io.read_scale_reference(tiny_dataset / "scale_reference.txt"), max_error=0.1)
    assert report["residual_median_m"] < 0.02
    # independent check: aligned poses against the truth (the pipeline itself never reads it)
    gt = io.read_poses(tiny_dataset / "ground_truth" / "poses.txt")
    errs = [pose_difference(Pose.from_rigid3d(im.cam_from_world()), gt[im.name]) for im in rec.images.values() if im.has_pose]
    assert np.median([e[0] for e in errs]) < 0.02 and np.median([e[1] for e in errs]) < 0.2
    stats = mapping.model_stats(rec)
    assert stats["points"] > 500 and 0 < stats["mean_reprojection_error_px"] < 2


def test_alignment_needs_three_registered_images(tiny_dataset, tmp_path):
    import pycolmap

    with pytest.raises(Exception, match="at least 3 are needed"):
        align.align_to_centres(pycolmap.Reconstruction(), {"db/0001.jpg": [0, 0, 0]})


def test_missing_image_is_named(tiny_dataset, tmp_path):
    with pytest.raises(Exception, match="image 'db/9999.jpg' not found"):
        features.extract(tmp_path / "db.db", tiny_dataset / "images", ["db/0001.jpg", "db/9999.jpg"])


@pytest.mark.skipif(not SACRE_COEUR.is_dir(), reason="shared/data/sacre_coeur not present")
def test_sacre_coeur_real_photos_register(tmp_path):
    names = sorted(p.name for p in SACRE_COEUR.glob("*.jpg"))
    rec, sizes = build(SACRE_COEUR, names, None, tmp_path)
    assert len(mapping.registered_names(rec)) >= 8
    assert mapping.model_stats(rec)["mean_reprojection_error_px"] < 2


def test_given_base_model_must_match_images(tiny_dataset, tmp_path):
    import pycolmap

    from refpose.sfm.base import load_model

    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[500, 320, 240], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    img = pycolmap.Image(name="db/not_there.jpg", camera_id=1, image_id=1)
    rec.add_image_with_trivial_frame(img, Pose.identity().to_rigid3d())
    (tmp_path / "model").mkdir()
    rec.write_text(str(tmp_path / "model"))
    with pytest.raises(Exception, match=r"1 image\(s\) of the model are not in images/, e.g. 'db/not_there.jpg'"):
        load_model(tmp_path / "model", tiny_dataset / "images")
    (tmp_path / "empty").mkdir()
    with pytest.raises(Exception, match="not a readable COLMAP model"):
        load_model(tmp_path / "empty", tiny_dataset / "images")


def test_unreadable_image_is_named(tiny_dataset, tmp_path):
    import shutil

    images = tmp_path / "images"
    shutil.copytree(tiny_dataset / "images" / "db", images / "db")
    (images / "db" / "0002.jpg").write_bytes(b"not a jpeg at all")
    with pytest.raises(Exception, match=r"could not read 1 image\(s\), e.g. 'db/0002.jpg'"):
        features.extract(tmp_path / "db.db", images, ["db/0001.jpg", "db/0002.jpg", "db/0003.jpg"])


def test_nothing_registers_is_a_clear_error(tmp_path):
    """Images that share nothing (independent noise): the mapper finds no model and says so."""
    import cv2

    rng = np.random.default_rng(0)
    (tmp_path / "images").mkdir()
    names = []
    for i in range(4):
        img = cv2.GaussianBlur(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), (0, 0), 2)
        cv2.imwrite(str(tmp_path / "images" / f"{i}.jpg"), img)
        names.append(f"{i}.jpg")
    with pytest.raises(mapping.NothingRegistered, match="registered no images"):
        build(tmp_path / "images", names, None, tmp_path)


def _tiny_copy(tiny_dataset, dst):
    import shutil

    shutil.copytree(tiny_dataset, dst, ignore=shutil.ignore_patterns("ground_truth", "depth"))
    return dst


def _base_files(root):
    """build_base's file arguments for the dataset folder ``root`` (as the rule declares them)."""
    from refpose.dataset import dataset_paths

    f = dataset_paths(root)
    return {
        "db_list": f.get("db"),
        "cameras": io.read_cameras(f["db_intrinsics"]) if "db_intrinsics" in f else None,
        "scale_reference": f.get("scale_reference"),
        "base_model": f.get("base_model"),
    }


def _extend_files(root):
    from refpose.dataset import dataset_paths

    f = dataset_paths(root)
    cameras = io.read_cameras(f["db_intrinsics"]) if "db_intrinsics" in f else None
    return {"extra": f.get("extra"), "sequences": f.get("sequences"), "cameras": cameras}


@pytest.fixture
def colmap_threads(monkeypatch):
    """{pycolmap call: the num_threads of its options, call by call}: the thread counts that reached COLMAP."""
    import pycolmap

    seen = {}
    for name, option in (
        ("extract_features", "extraction_options"),
        ("match_exhaustive", "matching_options"),
        ("match_image_pairs", "matching_options"),
        ("incremental_mapping", "options"),
        ("triangulate_points", "options"),
        ("VocabTreePairGenerator", 0),
    ):

        def spy(*a, _real=getattr(pycolmap, name), _name=name, _option=option, **kw):
            seen.setdefault(_name, []).append((a[_option] if isinstance(_option, int) else kw[_option]).num_threads)
            return _real(*a, **kw)

        monkeypatch.setattr(pycolmap, name, spy)
    return seen


def test_base_model_with_retrieval_pairs(tiny_dataset, tmp_path, colmap_threads):
    """Above sfm.exhaustive_max_images the database images are matched by vocabulary-tree retrieval;
    extraction runs on the ``threads`` given, the vocabulary tree, the matching and the mapping on the
    ``mapping_threads`` (3 and 2: no function's default)."""
    from refpose.sfm.base import build_base

    root = _tiny_copy(tiny_dataset, tmp_path / "ds")
    rep = build_base(
        root / "images",
        tmp_path / "base",
        tmp_path / "work",
        {"exhaustive_max_images": 8, "retrieval_num_images": 8},
        **_base_files(root),
        threads=3,
        mapping_threads=2,
    )
    assert colmap_threads == {
        "extract_features": [3],
        "VocabTreePairGenerator": [2],
        "match_image_pairs": [2],
        "incremental_mapping": [2],
    }
    assert rep["matching"]["pairs"] == "retrieval (vocabulary tree)"
    assert rep["matching"]["num_pairs"] < 16 * 15 // 2
    assert rep["registered_fraction"] >= 0.9 and rep["alignment"]["residual_median_m"] < 0.02


def test_given_base_model_is_kept_and_extended(tiny_dataset, tmp_path, colmap_threads):
    """A given base_model/ (text, no db_images.txt): its poses are kept bit for bit, its points are
    re-triangulated from refpose's features, and extra images register into it with its poses held; on
    the ``threads`` given."""
    import pycolmap

    from refpose.sfm.base import build_base
    from refpose.sfm.extend import extend

    root = _tiny_copy(tiny_dataset, tmp_path / "ds")
    made = build_base(root / "images", tmp_path / "made", tmp_path / "work0", {}, **_base_files(root), threads=2)
    colmap_threads.clear()
    (root / "base_model").mkdir()
    given = pycolmap.Reconstruction(str(tmp_path / "made"))
    given.write_text(str(root / "base_model"))
    for f in ("db_images.txt", "db_intrinsics.txt", "scale_reference.txt"):
        (root / f).unlink()
    rep = build_base(
        root / "images",
        tmp_path / "base",
        tmp_path / "work",
        {"exhaustive_max_images": 8},
        **_base_files(root),
        threads=3,
        mapping_threads=2,
    )
    assert colmap_threads == {"extract_features": [3], "match_image_pairs": [2], "triangulate_points": [2]}
    assert rep["retriangulation"]["pairs"] == "covisible in base_model/"
    assert rep["registered"] == made["registered"] and rep["stats"]["points"] > 0.8 * made["stats"]["points"]
    base = pycolmap.Reconstruction(str(tmp_path / "base"))
    for im in given.images.values():
        b = base.find_image_with_name(im.name)
        assert np.array_equal(np.asarray(im.cam_from_world().params), np.asarray(b.cam_from_world().params)), im.name
    colmap_threads.clear()
    ext = extend(
        root / "images",
        tmp_path / "base",
        tmp_path / "work" / "database.db",
        tmp_path / "ext",
        tmp_path / "work_ext",
        {"exhaustive_max_images": 8},
        **_extend_files(root),
        threads=3,
        base_given=True,
        mapping_threads=2,
    )
    assert colmap_threads == {
        "extract_features": [3],
        "VocabTreePairGenerator": [2],
        "match_image_pairs": [2],
        "incremental_mapping": [2],
    }
    assert ext["extra_registered_fraction"] == 1.0 and ext["sequence_registered"] >= 3
    assert ext["matching"]["pairs"] == "retrieval"
    # a given base model keeps its poses through the extension too (sfm.extend_base_poses auto), bit for bit
    assert ext["base_poses"] == "fixed"
    extended = pycolmap.Reconstruction(str(tmp_path / "ext"))
    for im in given.images.values():
        e = extended.find_image_with_name(im.name)
        assert np.array_equal(np.asarray(im.cam_from_world().params), np.asarray(e.cam_from_world().params)), im.name


def _database_tables(path) -> dict:
    """{table: every row, in key order} of a COLMAP database (sqlite), for comparing two databases."""
    import sqlite3

    con = sqlite3.connect(path)
    try:
        tables = [r[0] for r in con.execute("select name from sqlite_master where type = 'table'") if r[0] != "sqlite_sequence"]
        return {t: con.execute(f"select * from {t} order by 1").fetchall() for t in tables}
    finally:
        con.close()


def test_extraction_is_the_same_on_any_number_of_threads(tiny_dataset, tmp_path):
    """COLMAP numbers images in the order its extraction threads finish; features.extract numbers them
    first, so the database extracted on 1 and on 3 threads (then matched on 1, as a reproducible run
    matches) is the same row for row (images, cameras, frames, keypoints, descriptors, matches, two-view
    geometries), and the image ids follow the names' order."""
    from refpose.sfm.features import SiftConf

    root = _tiny_copy(tiny_dataset, tmp_path / "ds")
    names = io.read_image_list(root / "db_images.txt")
    cams = io.read_cameras(root / "db_intrinsics.txt")
    dbs = {}
    for run in ("1", "3", "3 again"):
        db = tmp_path / f"t{run}.db"
        threads = int(run[0])
        features.extract(db, root / "images", names, cams, SiftConf(max_num_features=1024, num_threads=threads))
        matching.match_exhaustive(db, 1)
        dbs[run] = _database_tables(db)
    assert dbs["1"]["images"] and dbs["1"]["two_view_geometries"] and dbs["1"]["keypoints"]
    for table, rows in dbs["1"].items():
        assert dbs["3"][table] == rows, table
    # the file itself is rewritten from its content (features.compact): two runs give the same bytes
    assert (tmp_path / "t3.db").read_bytes() == (tmp_path / "t3 again.db").read_bytes()
    assert [r[1] for r in sorted(dbs["3"]["images"])] == names  # (image_id, name, ...) in the list's order
