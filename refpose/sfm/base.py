"""The base SfM model: an existing COLMAP model of the database images, or one built from them."""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path

import pycolmap

from .. import io
from ..dataset import read_image_names
from ..errors import InputError
from . import align, features, keypoints, mapping, matching, retrieval
from .conf import SfmConf

log = logging.getLogger(__name__)


def read_model(path: Path):
    """Read a COLMAP model (text or binary) that has registered images; InputError naming it otherwise."""
    try:
        rec = pycolmap.Reconstruction(str(path))
    except Exception as e:  # pycolmap raises plain exceptions for unreadable models
        raise InputError(f"not a readable COLMAP model (cameras/images/points3D .bin or .txt): {e}", path) from None
    if rec.num_reg_images() == 0:
        raise InputError("the model has no registered images", path)
    return rec


def load_model(path: Path, images: Path):
    """:func:`read_model`, and check that every image it names is in ``images`` (a user's base_model/)."""
    rec = read_model(path)
    missing = sorted(im.name for im in rec.images.values() if not (images / im.name).is_file())
    if missing:
        raise InputError(f"{len(missing)} image(s) of the model are not in images/, e.g. {missing[0]!r}", path)
    return rec


def _fresh(work: Path) -> None:
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)


def match_database_images(database: Path, names: list[str], work: Path, conf: SfmConf, threads: int, given=None) -> dict:
    """Match the database images among themselves: all pairs up to ``sfm.exhaustive_max_images``;
    above it, the covisible pairs of a given model, or retrieval pairs (a vocabulary tree built from
    these images' own descriptors, pycolmap.VisualIndex). Returns how the pairs were chosen."""
    n_max = conf.exhaustive_max_images
    if len(names) <= n_max:
        log.info(f"exhaustive matching of {len(names) * (len(names) - 1) // 2} pairs")
        matching.match_exhaustive(database, threads)
        return {"pairs": "exhaustive", "num_pairs": len(names) * (len(names) - 1) // 2}
    k = conf.retrieval_num_images
    if given is not None and given.num_points3D() > 0:
        pairs = covisible_pairs(given, k)
        how = "covisible in base_model/"
    else:
        pairs = retrieval.pairs(database, work / "vocab_tree.bin", names, names, k, threads)
        how = "retrieval (vocabulary tree)"
    log.info(f"matching {len(pairs)} {how} pairs ({len(names)} images > sfm.exhaustive_max_images={n_max})")
    matching.match_pairs(database, pairs, work / "pairs.txt", threads)
    return {"pairs": how, "num_pairs": len(pairs)}


def covisible_pairs(rec, k: int) -> list[tuple[str, str]]:
    """For each registered image, the ``k`` images it shares most 3D points with."""
    from collections import Counter

    shared: dict[int, Counter] = {i: Counter() for i in rec.reg_image_ids()}
    for p in rec.points3D.values():
        ids = sorted({e.image_id for e in p.track.elements})
        for a in ids:
            shared[a].update(b for b in ids if b != a)
    pairs = set()
    for a, c in shared.items():
        for b, _ in c.most_common(k):
            pairs.add((min(a, b), max(a, b)))
    return sorted((rec.images[a].name, rec.images[b].name) for a, b in pairs)


def retriangulate(given, images: Path, work: Path, conf: SfmConf, threads: int, mapping_threads: int | None = None):
    """The given model with refpose's own SIFT features: extract them with the model's cameras, match,
    and triangulate with the model's poses held fixed (pycolmap.triangulate_points), so that new
    images can later be matched against it and registered. Poses come out exactly as given. Extraction
    runs on ``threads``, the rest on ``mapping_threads`` (default ``threads``)."""
    mapping_threads = mapping_threads or threads
    names = sorted(mapping.registered_names(given))
    cams = {im.name: given.cameras[im.camera_id] for im in given.images.values() if im.has_pose}
    db_path = work / "database.db"
    log.info(f"base_model/ given: extracting SIFT from its {len(names)} registered images")
    features.extract(db_path, images, names, cams, conf.sift(threads))
    how = match_database_images(db_path, names, work, conf, mapping_threads, given=given)
    # a reconstruction with the database's ids (rig = camera, one frame per image) and the given poses
    rec = pycolmap.Reconstruction()
    db = pycolmap.Database.open(str(db_path))
    try:
        for im in db.read_all_images():
            g = given.find_image_with_name(im.name)
            rec.add_camera_with_trivial_rig(db.read_camera(im.camera_id))
            rec.add_image_with_trivial_frame(
                pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id), g.cam_from_world()
            )
    finally:
        db.close()
    log.info("triangulating with the given poses fixed")
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = mapping_threads
    (work / "triangulated").mkdir(parents=True, exist_ok=True)
    tri = pycolmap.triangulate_points(rec, db_path, images, work / "triangulated", clear_points=True, options=opts)
    roundoff = mapping.restore_poses(tri, given)  # exactly the given poses
    return tri, {**how, "given_pose_roundoff_max": roundoff, "given_points": int(given.num_points3D())}


def build_base(
    images: Path,
    out: Path,
    work: Path,
    conf: dict | None = None,
    db_list: Path | None = None,
    cameras: dict | None = None,
    scale_reference: Path | None = None,
    base_model: Path | None = None,
    threads: int = 1,
    mapping_threads: int | None = None,
) -> dict:
    """Write the base model (COLMAP binary) to ``out`` and its SIFT features to ``work/database.db``;
    return the report written beside it. The model is ``base_model`` (a COLMAP model, re-triangulated
    with refpose's features) where given, else built from the images of ``db_list`` (db_images.txt) with
    the known ``cameras`` ({name: pycolmap.Camera}, from db_intrinsics.txt) and scaled onto the camera centres of ``scale_reference``. ``conf``:
    the ``sfm`` settings (:class:`refpose.sfm.conf.SfmConf`'s keys). COLMAP's extraction and the keypoint
    adjustment run on ``threads`` threads (the same result on any number), COLMAP's matching, mapping, adjustments and vocabulary tree on
    ``mapping_threads`` (default ``threads``; 1 in a reproducible run: :func:`refpose.reproducible.colmap_threads`)."""
    t0 = time.perf_counter()
    mapping_threads = mapping_threads or threads
    conf = SfmConf.from_conf(conf)
    db = read_image_names(db_list) if db_list else []
    db_cameras = cameras or {}
    centres = io.read_scale_reference(scale_reference) if scale_reference else {}
    report = {"source": None}
    _fresh(work)
    if base_model:
        given = load_model(Path(base_model), images)
        rec, report["retriangulation"] = retriangulate(given, images, work, conf, threads, mapping_threads)
        report["source"] = "base_model/ (poses as given, points re-triangulated from refpose's SIFT features)"
        unregistered = sorted(set(db) - mapping.registered_names(rec)) if db else []
    else:
        if not db:
            raise InputError("neither db_images.txt nor base_model/ is given; one of them is required", images.parent)
        log.info(f"extracting SIFT from {len(db)} database images")
        features.extract(work / "database.db", images, db, db_cameras or None, conf.sift(threads))
        report["matching"] = match_database_images(work / "database.db", db, work, conf, mapping_threads)
        log.info("incremental mapping")
        refine_intrinsics = conf.refine_intrinsics or not db_cameras
        rec, sizes = mapping.incremental(
            work / "database.db",
            images,
            work / "models",
            refine_intrinsics=refine_intrinsics,
            num_threads=mapping_threads,
            image_names=db,
        )
        report["source"] = "built from db_images.txt"
        report["models"] = sizes
        report["final_adjustment"] = keypoints.final_adjustment(
            rec, work / "database.db", images, conf, refine_intrinsics, mapping_threads, keypoint_threads=threads
        )
        if centres:
            report["alignment"] = align.align_to_centres(rec, centres, conf.align_max_error_m, source=str(scale_reference))
            removed = report["alignment"]["outliers"] if conf.remove_alignment_outliers else []
            for name in removed:
                # an image registered metres away from where it was taken: wrongly registered (e.g. on
                # a repeated facade); its points are dropped with it (tracks shorter than 2 vanish)
                rec.deregister_frame(rec.find_image_with_name(name).frame_id)
            report["removed_alignment_outliers"] = removed
            if removed:
                log.info(f"removed {len(removed)} image(s) whose centre is off their known position: {', '.join(removed)}")
        else:
            report["alignment"] = None
            log.warning("no scale_reference.txt; the model keeps COLMAP's arbitrary scale and gauge")
        unregistered = sorted(set(db) - mapping.registered_names(rec))
    n_db = len(db) if db else rec.num_images()
    report["db_images"] = n_db
    report["registered"] = int(rec.num_reg_images())
    report["registered_fraction"] = rec.num_reg_images() / n_db if n_db else None
    report["unregistered"] = unregistered
    report["stats"] = mapping.model_stats(rec)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    mapping.write_model(rec, out)
    log.info(f"base model: {report['registered']} images registered, {len(unregistered)} not; {report['stats']['points']} points")
    return report
