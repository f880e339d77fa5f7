"""One day photo localized against the fixed extended SfM model (hloc-style: explicit paths in, a record out).

A day photo named in ``day_night_pairs.txt`` but not in ``extra_day_images.txt`` does not join the model:
it gets a job of its own, so that adding a night query and its day photo reruns neither the SfM nor the
MVS nor the other queries. Its SIFT features (extracted exactly as the model's, ``features.extract``, into
a temporary database of its own: the model's database is another job's output and is only read) are
matched against the most similar registered model images and their covisible images; the matched model
keypoints' 3D points give 2D-3D correspondences, and pycolmap's LO-RANSAC + non-linear refinement gives
the pose. Bad input of this one photo never raises: the record says ``failed`` and why."""

from __future__ import annotations

import sqlite3
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pycolmap

from ..cameras import camera_to_line
from ..errors import InputError
from ..features.base import Features
from ..features.matchers import RatioTest
from ..poses import Pose
from . import features, retrieval
from .base import read_model
from .conf import SfmConf


@dataclass(frozen=True)
class LocalizeConf:
    sift: features.SiftConf = features.SiftConf()  # the model's SIFT settings (same features on both sides)
    num_candidates: int = 20  # most similar model images matched (the paper's baselines use 20)
    num_covisible: int = 10  # then the images sharing most 3D points with those (0: none)
    exhaustive_max_images: int = 150  # up to this many model images: ranked by matching all; above: vocabulary tree
    max_ratio: float = 0.8  # Lowe's ratio, both directions (COLMAP's SIFT matcher default)
    min_inliers: int = 30  # accepted with at least this many inliers (COLMAP's abs_pose_min_num_inliers)
    max_error_px: float = 12.0  # RANSAC reprojection threshold (COLMAP's abs_pose_max_error)

    @classmethod
    def from_sfm(cls, sfm: dict | SfmConf | None = None, threads: int = 1) -> "LocalizeConf":
        """The localization of the workflow: the model's SIFT settings and matching limit from its ``sfm``
        section, the other fields' defaults."""
        sfm = sfm if isinstance(sfm, SfmConf) else SfmConf.from_conf(sfm)
        return cls(sift=sfm.sift(threads), exhaustive_max_images=sfm.exhaustive_max_images)


def localize(
    model_dir: Path,
    database: Path,
    images: Path,
    name: str,
    camera: pycolmap.Camera | None = None,
    conf: LocalizeConf = LocalizeConf(),
    threads: int = 1,
) -> dict:
    """Localize ``images/name`` against the model in ``model_dir`` whose SIFT features are in ``database``
    (image names as in the model); return the record: ``status`` "localized" | "failed", ``reason`` (a
    sentence), ``pose`` (``Pose.to_record()``, None unless localized), ``num_inliers``, ``num_correspondences``
    (2D-3D, one per photo keypoint), ``candidates`` (model images matched: retrieved, then covisible),
    ``retrieval`` (how they were chosen), ``camera`` (the line of the camera used, refined when guessed),
    ``camera_source`` and ``seconds``. A model image named ``name`` is left out (never matched to itself).

    ``camera``: the photo's intrinsics (db_intrinsics.txt), kept fixed; None: COLMAP's guess at extraction
    (SIMPLE_RADIAL, focal length from EXIF, else 1.2 × max(width, height)), estimated by RANSAC when there
    is no EXIF focal and refined with the distortion. Above ``conf.exhaustive_max_images`` model images the
    candidates come from a vocabulary tree trained on the model's descriptors in this job (retrieval.pairs,
    on a temporary database holding the photo and the model images' features: minutes on a large model).
    An unreadable model or database raises InputError; the photo itself never does."""
    t0 = time.perf_counter()
    rec = read_model(model_dir)  # its images need not be on disk: their features are in the database
    model = model_features(database, rec, exclude=name)
    record = {
        "name": name,
        "status": "failed",
        "reason": None,
        "pose": None,
        "num_inliers": 0,
        "num_correspondences": 0,
        "candidates": [],
        "retrieval": None,
        "camera": None,
        "camera_source": None,
    }

    def done(reason: str) -> dict:
        record["reason"] = reason
        record["seconds"] = round(time.perf_counter() - t0, 2)
        return record

    with tempfile.TemporaryDirectory(prefix="refpose_localize_") as tmp:
        photo = photo_features(Path(tmp), images, name, camera, replace(conf.sift, num_threads=threads))
        if isinstance(photo, str):
            return done(photo)
        feats, cam = photo
        record["camera"] = camera_to_line(cam)
        guessed = camera is None
        record["camera_source"] = (
            "given, fixed"
            if not guessed
            else f"guessed by COLMAP ({cam.model.name}, focal length {cam.focal_length:.1f} "
            f"{'from EXIF' if cam.has_prior_focal_length else '= 1.2 × max(width, height)'}), refined"
        )
        if len(feats) == 0:
            return done("no SIFT features in the photo (blank or unreadable content)")
        matcher = RatioTest(conf.max_ratio)
        if len(model) <= conf.exhaustive_max_images:
            pool = {n: matcher(feats, m.features) for n, m in model.items()}
            ranked = sorted(pool, key=lambda n: -int(model[n].point3D_ids[pool[n][:, 1]].astype(bool).sum()))
            record["retrieval"] = f"ranked by 2D-3D matches against all {len(model)} model images"
        else:
            pool = {}
            ranked = _retrieve(Path(tmp) / "photo.db", name, model, conf.num_candidates, threads)
            record["retrieval"] = f"vocabulary tree over {len(model)} model images"
        cands = ranked[: conf.num_candidates]
        cands += _covisible(rec, cands, conf.num_covisible, exclude=name)
        record["candidates"] = cands
        matches = {n: pool[n] if n in pool else matcher(feats, model[n].features) for n in cands}
        kp_idx, p3d = correspondences(matches, {n: model[n].point3D_ids for n in cands})
    record["num_correspondences"] = len(kp_idx)
    if len(kp_idx) < max(conf.min_inliers, 4):
        return done(f"{len(kp_idx)} 2D-3D matches, needs at least {max(conf.min_inliers, 4)}")
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.estimate_focal_length = guessed and not cam.has_prior_focal_length
    est.ransac.max_error = conf.max_error_px
    est.ransac.random_seed = 0  # the same photo and model give the same pose
    est.ransac.num_threads = threads
    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.refine_focal_length = ref.refine_extra_params = guessed
    points3D = np.array([rec.points3D[i].xyz for i in p3d], np.float64)
    ans = pycolmap.estimate_and_refine_absolute_pose(feats.keypoints[kp_idx].astype(np.float64), points3D, cam, est, ref)
    if ans is None:
        return done(f"RANSAC found no pose from {len(kp_idx)} 2D-3D matches")
    n_in = int(np.sum(ans["inlier_mask"]))
    record["num_inliers"] = n_in
    if n_in < conf.min_inliers:
        return done(f"{n_in} inliers among {len(kp_idx)} 2D-3D matches (needs at least {conf.min_inliers})")
    record["status"] = "localized"
    record["pose"] = Pose.from_rigid3d(ans["cam_from_world"]).to_record()
    record["camera"] = camera_to_line(cam)  # refined in place when guessed
    return done(f"{n_in} inliers among {len(kp_idx)} 2D-3D matches")


@dataclass
class _ModelImage:
    keypoints: np.ndarray  # (N, 2) float32 SIFT keypoints (COLMAP pixel convention, as the model's points2D)
    descriptors: np.ndarray  # (N, 128) uint8 SIFT descriptors, as COLMAP stores them
    point3D_ids: np.ndarray  # per keypoint, the model's 3D point id (0: none)

    @property
    def features(self) -> Features:
        return Features(self.keypoints, self.descriptors.astype(np.float32), np.ones(len(self.keypoints), np.float32), (0, 0))


def model_features(database: Path, rec, exclude: str | None = None, names=None) -> dict[str, _ModelImage]:
    """The SIFT features of every registered image of ``rec`` (but ``exclude``; only ``names`` where given)
    from ``database``.
    Read through SQLite in read-only mode: pycolmap.Database.open writes to the file (a schema
    transaction that changes its header and modification time, which would make Snakemake rerun the
    jobs downstream of it, and locks it against the other queries' jobs reading it at the same time)."""
    if not database.is_file():
        raise InputError("the extended model's feature database is missing", database)
    wanted = [im for im in rec.images.values() if im.has_pose and im.name != exclude and (names is None or im.name in names)]
    out = {}
    try:
        con = sqlite3.connect(f"{database.resolve().as_uri()}?mode=ro", uri=True)
        try:
            ids = dict(con.execute("SELECT name, image_id FROM images"))
            for im in wanted:  # the model's images only, one at a time (the database also holds matches)
                i = ids.get(im.name)
                kp = con.execute("SELECT rows, cols, data FROM keypoints WHERE image_id = ?", (i,)).fetchone()
                desc = con.execute("SELECT rows, cols, data FROM descriptors WHERE image_id = ?", (i,)).fetchone()
                if kp is None or desc is None:
                    raise InputError(f"registered image {im.name!r} of the model has no features in the database", database)
                (n, c, kp), (nd, cd, desc) = kp, desc
                if n != len(im.points2D) or nd != n or cd != 128 or len(desc) != n * 128 or len(kp) != n * c * 4:
                    raise InputError(
                        f"image {im.name!r}: {n} keypoints and {nd} descriptors of length {cd} in the database, "
                        f"{len(im.points2D)} points in the model: not this model's SIFT database",
                        database,
                    )
                out[im.name] = _ModelImage(
                    np.frombuffer(kp, np.float32).reshape(n, c)[:, :2].copy(),
                    np.frombuffer(desc, np.uint8).reshape(n, 128),
                    point3D_ids(im),
                )
        finally:
            con.close()
    except sqlite3.Error as e:
        raise InputError(f"not a readable COLMAP database: {e}", database) from None
    return out


def point3D_ids(image) -> np.ndarray:
    """The model's 3D point id of each keypoint of a pycolmap image (0: none), in keypoint order."""
    return np.array([p.point3D_id if p.has_point3D() else 0 for p in image.points2D], np.int64)


def photo_features(tmp: Path, images: Path, name: str, camera, sift: features.SiftConf):
    """(Features, camera) of the photo, extracted with the model's settings into a database of its own;
    a sentence saying why not when the image is missing or unreadable."""
    if not (images / name).is_file():
        return f"no image file {images / name}"
    try:
        features.extract(tmp / "photo.db", images, [name], {name: camera} if camera is not None else None, sift)
    except InputError as e:
        return f"unreadable image: {e.problem}"
    db = pycolmap.Database.open(str(tmp / "photo.db"))
    try:
        im = db.read_image_with_name(name)
        cam = db.read_camera(im.camera_id)
        kp = db.read_keypoints(im.image_id)
        desc = db.read_descriptors(im.image_id).data.astype(np.float32)
    finally:
        db.close()
    kp = kp[:, :2].copy() if len(kp) else np.zeros((0, 2), np.float32)
    return Features(kp, desc.reshape(-1, 128), np.ones(len(kp), np.float32), (cam.width, cam.height)), cam


def _retrieve(photo_db: Path, name: str, model: dict[str, _ModelImage], k: int, threads: int) -> list[str]:
    """The ``k`` model images most similar to the photo (the only image of ``photo_db``) by a vocabulary
    tree (retrieval.pairs): the model images' keypoints and descriptors are written into ``photo_db``
    first, as pycolmap's pair generator reads both sides from one database (pycolmap.VisualIndex.query
    returns nothing to Python)."""
    db = pycolmap.Database.open(str(photo_db))
    try:
        cam_id = db.read_image_with_name(name).camera_id
        for n, m in model.items():
            new = db.write_image(pycolmap.Image(name=n, camera_id=cam_id))
            db.write_keypoints(new, m.keypoints)
            db.write_descriptors(new, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, m.descriptors))
    finally:
        db.close()
    # k + 1: the pair generator counts the photo itself among its most similar images
    found = retrieval.pairs(photo_db, photo_db.parent / "vocab_tree.bin", [name], list(model), k + 1, threads)
    return [b if a == name else a for a, b in found if name in (a, b)][:k]


def _covisible(rec, names: list[str], k: int, exclude: str) -> list[str]:
    """The ``k`` registered images (not in ``names``, not ``exclude``) that share most 3D points with the images ``names``."""
    if k <= 0:
        return []
    ids = {rec.find_image_with_name(n).image_id for n in names}
    own = rec.find_image_with_name(exclude)
    skip = ids | ({own.image_id} if own is not None else set())
    shared: Counter = Counter()
    for i in ids:
        for p in rec.images[i].points2D:
            if p.has_point3D():
                shared.update(e.image_id for e in rec.points3D[p.point3D_id].track.elements if e.image_id not in skip)
    return [rec.images[i].name for i, _ in shared.most_common(k)]


def correspondences(matches: dict[str, np.ndarray], point3D_ids: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """2D-3D correspondences of a photo through the matches ``matches`` ({model image: (M, 2) indices of
    the photo's and the model image's keypoints}) and ``point3D_ids`` ({model image: the 3D point id of
    each of its keypoints, 0: none}): (photo keypoint indices, 3D point ids), one 3D point per photo keypoint: the one most candidate
    images vote for (the same 3D point reached through several images counts once; a keypoint matched to
    different 3D points keeps the most voted, so that inlier counts count distinct photo keypoints)."""
    votes: dict[int, Counter] = {}
    for n, m in matches.items():
        ids = point3D_ids[n][m[:, 1]]
        for q, p in zip(m[ids > 0, 0].tolist(), ids[ids > 0].tolist()):
            votes.setdefault(q, Counter())[p] += 1
    kp = np.array(sorted(votes), np.int64)
    return kp, np.array([votes[q].most_common(1)[0][0] for q in kp], np.int64)
