"""One night query registered directly against the SfM model (the paper's baselines, Sect. 5.3): its
features matched against the chosen model images (refpose.baselines.select), the matched model keypoints'
3D points giving 2D-3D correspondences (one 3D point per query keypoint, refpose.sfm.localize.correspondences),
then LO-RANSAC P3P + non-linear refinement and acceptance by effective inliers exactly as the refinement
(refpose.refine.geometry). A query that cannot be registered is a result: status ``failed`` and a reason."""

from __future__ import annotations

import logging
import time

import numpy as np

from ..poses import Pose
from ..refine.geometry import effective_inliers, reprojection_errors, solve_pose
from ..sfm.localize import correspondences
from . import select
from .conf import BaselineConf

log = logging.getLogger(__name__)


def register(points2D: np.ndarray, points3D: np.ndarray, camera, accept) -> dict:
    """The pose from 2D-3D correspondences (``points2D`` in COLMAP pixels) and whether it is accepted:
    {status ('registered' | 'failed'), reason, pose (record, None unless registered), num_correspondences,
    num_inliers, num_effective_inliers, mean_reprojection_error_px}. ``accept``: the refinement's
    settings (RefineConf): its RANSAC threshold, effective-inlier cell and minimum, and minimum matches."""
    n = len(points2D)
    out = {
        "status": "failed",
        "reason": None,
        "pose": None,
        "num_correspondences": int(n),
        "num_inliers": 0,
        "num_effective_inliers": 0,
        "mean_reprojection_error_px": None,
    }
    need = max(4, accept.min_matches)
    if n < need:
        out["reason"] = f"{n} 2D-3D correspondences, needs at least {need}"
        return out
    sol = solve_pose(points2D, points3D, camera, accept)
    if sol is None:
        out["reason"] = f"LO-RANSAC found no pose from {n} 2D-3D correspondences"
        return out
    pose, inl, cam = sol
    eff = effective_inliers(points2D[inl], accept.cell_px)
    err = reprojection_errors(points2D[inl], points3D[inl], cam, pose)
    out.update(
        num_inliers=int(inl.sum()),
        num_effective_inliers=int(eff),
        mean_reprojection_error_px=float(err.mean()) if len(err) else None,
    )
    if eff > accept.min_effective_inliers:
        out.update(status="registered", pose=pose.to_record())
        out["reason"] = f"{eff} effective inliers (> {accept.min_effective_inliers}) of {int(inl.sum())} inliers among {n}"
    else:
        out["reason"] = f"{eff} effective inliers (needs > {accept.min_effective_inliers}) of {int(inl.sum())} inliers among {n}"
    return out


class Source:
    """What a baseline matches with: the model whose 3D points the correspondences go through (``rec``),
    the features of its images and of the query, and the matcher. Subclasses: SIFT (the SfM database's
    features) and learned (the re-triangulated model's features)."""

    method = "?"
    features = "?"
    rec = None
    offset = 0.0  # added to the query's keypoints to give COLMAP pixels

    def query_features(self, images, name: str, camera):
        """Features of the query image, or a sentence saying why there are none."""
        raise NotImplementedError

    def model_features(self, names: list[str]) -> dict:
        """{name: (Features, point3D id of each keypoint)} of the model images ``names`` (those it has)."""
        raise NotImplementedError

    def match(self, f0, f1) -> np.ndarray:
        raise NotImplementedError


def failed_record(source: Source, name: str, reason: str | None, day: str | None = None) -> dict:
    """A query's baseline record before its registration (status failed, ``reason``): the fields of
    :func:`run_query`'s records; a batch job (rule baseline_batch) writes it for a query whose job raised."""
    return {
        "query": name,
        "method": source.method,
        "features": source.features,
        "status": "failed",
        "reason": reason,
        "pose": None,
        "day": day,
        "candidates": [],
        "selection": None,
        "num_matches": 0,
        "num_correspondences": 0,
        "num_inliers": 0,
        "num_effective_inliers": 0,
        "mean_reprojection_error_px": None,
    }


def run_query(source: Source, initial: dict, images, selection_model, conf: BaselineConf, accept) -> dict:
    """The baseline record of one query from its initial-pose record (initial/<query>.json: name, camera,
    day photo, initial pose): {query, method, features, status, reason, pose, candidates, selection,
    num_matches, num_correspondences, num_inliers, num_effective_inliers, mean_reprojection_error_px,
    seconds}. The candidates are chosen in ``selection_model`` (the same images for every baseline);
    bad input of this query never raises."""
    from .. import io
    from ..errors import InputError

    t0 = time.perf_counter()
    name = initial["query"]
    out = failed_record(source, name, None, initial.get("day"))

    def done(reason=None):
        if reason:
            out["reason"] = reason
        out["seconds"] = round(time.perf_counter() - t0, 3)
        (log.info if out["status"] == "registered" else log.warning)(f"{name}: {source.method}: {out['status']}: {out['reason']}")
        return out

    try:
        camera = io.camera_from_record(initial["camera"])
    except (InputError, KeyError, TypeError) as e:
        return done(f"its line in queries_with_intrinsics.txt: {e}")
    pose = Pose.from_record(initial["pose"]) if initial.get("pose") else None
    cands, how = select.candidates(selection_model, initial.get("day"), camera, pose, conf.num_covisible)
    out["selection"] = how
    if not cands:
        return done(f"no model images to match against ({how})")
    try:
        q = source.query_features(images, name, camera)
    except Exception as e:  # a broken image or a failing network: this query only
        log.debug("query features", exc_info=True)
        q = f"{type(e).__name__}: {e}"
    if isinstance(q, str):
        return done(f"query image: {q}")
    if len(q) == 0:
        return done("no features in the query image")
    model = source.model_features(cands)
    out["candidates"] = [n for n in cands if n in model]
    matches = {n: source.match(q, f) for n, (f, _) in model.items()}
    out["num_matches"] = int(sum(len(m) for m in matches.values()))
    kp, p3d = correspondences(matches, {n: ids for n, (_, ids) in model.items()})
    points2D = q.keypoints[kp].astype(np.float64) + source.offset
    points3D = np.array([source.rec.points3D[int(i)].xyz for i in p3d], np.float64).reshape(-1, 3)
    out.update(register(points2D, points3D, camera, accept))
    return done()


def collect(records: list[dict]) -> tuple[dict[str, Pose], dict]:
    """({query: pose} of the registered queries, summary) of one baseline's per-query records."""
    poses = {r["query"]: Pose.from_record(r["pose"]) for r in records if r["status"] == "registered"}
    keep = ("status", "reason", "pose", "day", "selection", "num_matches", "num_correspondences", "num_inliers")
    keep += ("num_effective_inliers", "mean_reprojection_error_px", "seconds")
    methods = sorted({r["method"] for r in records})
    return poses, {
        "method": methods[0] if len(methods) == 1 else methods,
        "features": sorted({r["features"] for r in records}),
        "n_queries": len(records),
        "registered": len(poses),
        "failed": len(records) - len(poses),
        "queries": {r["query"]: {k: r.get(k) for k in keep} for r in records},
    }
