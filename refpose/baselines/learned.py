"""The learned-feature baseline (the role D2-Net plays in the paper): the model re-triangulated with a
learned feature configuration of the refinement's registry (refpose.features.CONFS), then each query
registered against it with the same features.

Re-triangulation (hloc's triangulation with known poses): features on every model image; each image
matched with its ``triangulation_pairs`` most covisible images (refpose.sfm.base.covisible_pairs); matches
farther than ``max_epipolar_error_px`` from the epipolar line of the known relative pose are dropped (no
RANSAC: the poses are known); then ``pycolmap.triangulate_points`` with the poses held fixed (exactly: the
round-off is undone). The features of the model images are stored beside the model (``features.npz``,
read without pickle) for the per-query jobs."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from ..cameras import COLMAP_FROM_OPENCV
from ..errors import ConfigError, InputError
from ..features.base import Features
from .conf import BaselineConf
from .register import Source

log = logging.getLogger(__name__)


def feature_name(conf: BaselineConf) -> str:
    """The learned baseline's feature configuration: ``conf.learned_features``, else the refinement's default."""
    from ..refine.conf import RefineConf

    return conf.learned_features or RefineConf.features


def make_features(name: str, d2net_weights: str | None = None):
    """Extractor and matcher of configuration ``name`` (baselines.learned_features); D2-Net needs its
    weights file (refine.d2net_weights): a ConfigError naming both settings before anything runs."""
    from .. import features

    if name not in features.CONFS:
        raise ConfigError(
            f"baselines.learned_features: unknown feature configuration {name!r}; choose one of {', '.join(features.CONFS)}"
        )
    if name == "d2net" and (not d2net_weights or not Path(d2net_weights).is_file()):
        raise ConfigError(
            "baselines.learned_features is 'd2net', whose weights ship on no PyPI package: set refine.d2net_weights "
            f"to the path of D2-Net's d2_tf.pth ({'not set' if not d2net_weights else f'{d2net_weights} does not exist'})"
        )
    return features.make(name, weights=d2net_weights if name == "d2net" else None)


def save_features(path: Path, feats: dict[str, Features]) -> None:
    """The features of the model images in one .npz (descriptors as float16), atomically."""
    from .. import io

    arrays = {"names": np.array(list(feats), dtype=str)}
    for i, f in enumerate(feats.values()):
        arrays[f"keypoints_{i}"] = f.keypoints.astype(np.float32)
        arrays[f"descriptors_{i}"] = f.descriptors.astype(np.float16)
        arrays[f"scores_{i}"] = f.scores.astype(np.float32)
        arrays[f"size_{i}"] = np.array(f.image_size, np.int64)
    with io.atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def load_features(path: Path, names) -> dict[str, Features]:
    """The stored features of the images ``names`` (those it has); nothing is unpickled."""
    try:
        with np.load(path, allow_pickle=False) as z:
            index = {str(n): i for i, n in enumerate(z["names"])}
            out = {}
            for n in names:
                if n in index:
                    i = index[n]
                    size = tuple(int(v) for v in z[f"size_{i}"])
                    out[n] = Features(z[f"keypoints_{i}"], z[f"descriptors_{i}"].astype(np.float32), z[f"scores_{i}"], size)
            return out
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"not a readable feature file of the learned baseline: {e}", path) from None


def epipolar_inliers(cam_a, pose_a, cam_b, pose_b, uv_a: np.ndarray, uv_b: np.ndarray, max_error_px: float) -> np.ndarray:
    """Matches (COLMAP pixels ``uv_a`` ↔ ``uv_b``) within ``max_error_px`` of the epipolar lines of the
    known relative pose, in both images (distances in normalised coordinates times each camera's mean
    focal length; distortion removed through pycolmap's ``cam_from_img``)."""
    if len(uv_a) == 0:
        return np.zeros(0, bool)
    rel = pose_b @ pose_a.inverse()  # cam_b from cam_a
    t = rel.t
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ rel.R
    xa = np.c_[np.asarray(cam_a.cam_from_img(uv_a.astype(np.float64))), np.ones(len(uv_a))]
    xb = np.c_[np.asarray(cam_b.cam_from_img(uv_b.astype(np.float64))), np.ones(len(uv_b))]
    la = xa @ E.T  # epipolar lines in b
    lb = xb @ E  # epipolar lines in a
    r = np.abs(np.sum(xb * la, axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        db = r / np.linalg.norm(la[:, :2], axis=1) * cam_b.mean_focal_length()
        da = r / np.linalg.norm(lb[:, :2], axis=1) * cam_a.mean_focal_length()
    return np.isfinite(da) & np.isfinite(db) & (da <= max_error_px) & (db <= max_error_px)


def triangulate(
    model_dir: Path,
    images: Path,
    out_dir: Path,
    features_path: Path,
    work: Path,
    conf: BaselineConf = BaselineConf(),
    d2net_weights: str | None = None,
    threads: int = 1,
) -> dict:
    """Re-triangulate the model in ``model_dir`` with ``conf.learned_features`` into ``out_dir`` (COLMAP
    binary, the same cameras and poses, new points), store the model images' features in
    ``features_path``; ``work``: a fresh folder for the database. Returns the report."""
    import pycolmap

    from .. import io
    from ..poses import image_pose
    from ..sfm import mapping
    from ..sfm.base import covisible_pairs, read_model

    t0 = time.perf_counter()
    name = feature_name(conf)
    extractor, matcher = make_features(name, d2net_weights)
    rec = read_model(model_dir)
    regs = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.image_id)
    missing = [im.name for im in regs if not (Path(images) / im.name).is_file()]
    if missing:
        raise InputError(f"{len(missing)} image(s) of the model are not in the images folder, e.g. {missing[0]!r}", images)
    feats: dict[str, Features] = {}
    for k, im in enumerate(regs, 1):
        feats[im.name] = extractor(io.read_image(Path(images) / im.name))
        if k % 10 == 0 or k == len(regs):
            log.info(f"{name}: features of {k}/{len(regs)} model images ({time.perf_counter() - t0:.0f} s)")
    t_extract = time.perf_counter() - t0
    # an empty model with the same cameras, images and poses (ids kept), and its database
    empty = pycolmap.Reconstruction()
    for cid in sorted({im.camera_id for im in regs}):
        empty.add_camera_with_trivial_rig(rec.cameras[cid])
    for im in regs:
        empty.add_image_with_trivial_frame(
            pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id), im.cam_from_world()
        )
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    db_path = work / "database.db"
    db_path.unlink(missing_ok=True)
    db = pycolmap.Database.open(str(db_path))
    by_name = {im.name: im for im in regs}
    pairs = covisible_pairs(rec, conf.triangulation_pairs)
    n_matches = n_kept = 0
    try:
        for c in empty.cameras.values():
            db.write_camera(c, use_camera_id=True)
        for r in empty.rigs.values():
            db.write_rig(r, use_rig_id=True)
        for f in empty.frames.values():
            db.write_frame(f, use_frame_id=True)
        for im in empty.images.values():
            db.write_image(im, use_image_id=True)
            db.write_keypoints(im.image_id, (feats[im.name].keypoints + COLMAP_FROM_OPENCV).astype(np.float32))
        t1 = time.perf_counter()
        for k, (a, b) in enumerate(pairs, 1):
            ia, ib = by_name[a], by_name[b]
            m = matcher(feats[a], feats[b])
            uv_a = feats[a].keypoints[m[:, 0]] + COLMAP_FROM_OPENCV
            uv_b = feats[b].keypoints[m[:, 1]] + COLMAP_FROM_OPENCV
            ok = epipolar_inliers(
                rec.cameras[ia.camera_id],
                image_pose(ia),
                rec.cameras[ib.camera_id],
                image_pose(ib),
                uv_a,
                uv_b,
                conf.max_epipolar_error_px,
            )
            m32 = m.astype(np.uint32)
            db.write_matches(ia.image_id, ib.image_id, m32)
            g = pycolmap.TwoViewGeometry()
            g.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            g.inlier_matches = m32[ok]
            db.write_two_view_geometry(ia.image_id, ib.image_id, g)
            n_matches += len(m)
            n_kept += int(ok.sum())
            if k % 50 == 0 or k == len(pairs):
                log.info(f"matched {k}/{len(pairs)} covisible pairs: {n_kept} of {n_matches} matches on their epipolar lines")
        t_match = time.perf_counter() - t1
    finally:
        db.close()
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = threads
    (work / "triangulated").mkdir(exist_ok=True)
    t2 = time.perf_counter()
    tri = pycolmap.triangulate_points(empty, db_path, images, work / "triangulated", clear_points=True, options=opts)
    t_tri = time.perf_counter() - t2
    roundoff = mapping.restore_poses(tri, rec)
    mapping.write_model(tri, out_dir)
    save_features(Path(features_path), feats)
    stats = mapping.model_stats(tri)
    report = {
        "features": name,
        "images": len(regs),
        "pairs": len(pairs),
        "matches": n_matches,
        "matches_on_epipolar_lines": n_kept,
        "keypoints_median": float(np.median([len(f) for f in feats.values()])) if feats else 0,
        "stats": stats,
        "sift_points": int(rec.num_points3D()),
        "pose_roundoff_max": roundoff,
        "seconds": {"extract": round(t_extract, 1), "match": round(t_match, 1), "triangulate": round(t_tri, 1)},
    }
    log.info(f"learned model: {stats['points']} points from {len(pairs)} pairs (the SIFT model has {report['sift_points']})")
    return report


class LearnedSource(Source):
    method = "learned"

    def __init__(self, model_dir: Path, features_path: Path, conf: BaselineConf, d2net_weights: str | None = None):
        from ..sfm.base import read_model

        self.rec = read_model(model_dir)
        self.features_path = Path(features_path)
        self.features = feature_name(conf)
        self.extractor, self.matcher = make_features(self.features, d2net_weights)
        self.offset = COLMAP_FROM_OPENCV  # the extractors give OpenCV pixels

    def query_features(self, images, name, camera):
        from .. import io

        path = Path(images) / name
        if not path.is_file():
            return f"no image file {path}"
        rgb = io.read_image(path)
        if (rgb.shape[1], rgb.shape[0]) != (camera.width, camera.height):
            return f"{path} is {rgb.shape[1]}x{rgb.shape[0]} but its intrinsics say {camera.width}x{camera.height}"
        return self.extractor(rgb)

    def model_features(self, names):
        from ..sfm.localize import point3D_ids

        feats = load_features(self.features_path, names)
        out = {}
        for n, f in feats.items():
            im = self.rec.find_image_with_name(n)
            if im is None or len(im.points2D) != len(f):
                continue
            out[n] = (f, point3D_ids(im))
        return out

    def match(self, f0, f1):
        return self.matcher(f0, f1)
