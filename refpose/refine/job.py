"""One query's job: the refiner it needs, the refinement with its fallback configuration, and the
job's outputs (JSON record, inlier table, figure) — also when the query's input is bad."""

from __future__ import annotations

import logging

import numpy as np

from ..errors import InputError
from ..poses import Pose
from .conf import RefineConf, conf_dict
from .loop import Refiner

log = logging.getLogger(__name__)

INLIER_COLUMNS = ("u", "v", "X", "Y", "Z")


def run_query(
    name: str,
    image_path,
    camera,
    initial_pose: Pose | None,
    mesh_path,
    conf: RefineConf,
    refiner: Refiner | None = None,
    invsfm=None,
):
    """Refine one query; never raises for bad input of this query (missing or unreadable image, no
    initial pose, a mesh that does not load, nothing rendered): the result then has status 'failed'
    (or 'skipped' without an initial pose) and a reason. ``invsfm``: the invSfM renderer where
    ``conf.views`` names it (refpose.invsfm.load_renderer). Returns (json dict, inliers table (pandas), figure RGB)."""
    import pandas as pd

    from ..figures import refinement_figure
    from ..io import read_image

    base = {"query": name, "features": conf.features, "renderer": conf.renderer, "settings": conf_dict(conf)}

    def failed(reason, pose=None, real=None, exc_info=False):
        return not_refined(name, (camera.width, camera.height), conf, "failed", reason, pose, real, exc_info)

    if initial_pose is None:
        return not_refined(
            name,
            (camera.width, camera.height),
            conf,
            "skipped",
            "no initial pose (neither given in initial_poses.txt nor from a day photo; see initial_report.json)",
        )
    try:
        real = read_image(image_path)
    except Exception as e:  # missing or unreadable: this query only
        return failed(f"query image {image_path}: {e}", initial_pose)
    if (real.shape[1], real.shape[0]) != (camera.width, camera.height):
        return failed(
            f"query image {image_path} is {real.shape[1]}x{real.shape[0]} but its intrinsics say {camera.width}x{camera.height}",
            initial_pose,
            real,
        )
    if refiner is None:
        from ..render import make_renderer

        try:
            renderer = make_renderer(conf.renderer, mesh_path)
        except Exception as e:  # the mesh rule checks the mesh it writes (refpose.mvs.mesh.check_mesh)
            why = e.problem if isinstance(e, InputError) else f"{type(e).__name__}: {e}"
            return failed(f"mesh {mesh_path} could not be used: {why}", initial_pose, real)
        refiner = Refiner(renderer, *_features(conf.features, conf), conf, invsfm)  # a configuration error stops the job
    attempts = []
    try:
        res = refiner.refine(real, camera, initial_pose)
        if res.status == "failed" and conf.fallback_features and not res.nothing_rendered:
            attempts.append({"features": conf.features, "status": res.status, "reason": res.reason, "iterations": res.iterations})
            log.info(f"{name}: {conf.features} failed ({res.reason}); trying {conf.fallback_features}")
            fallback = Refiner(refiner.renderer, *_features(conf.fallback_features, conf), conf, refiner.invsfm)
            res = fallback.refine(real, camera, initial_pose)
            base["features"] = conf.fallback_features
    except Exception as e:
        return failed(f"error during refinement: {type(e).__name__}: {e}", initial_pose, real, exc_info=True)
    out = {**base, **res.to_json(name), "attempts": attempts}
    log.info(f"{name}: {res.status}: {res.reason}")
    table = pd.DataFrame(res.inliers) if res.inliers is not None else _no_inliers()
    v = res.verification or {}
    fig = refinement_figure(
        real,
        res.renders.get("initial"),
        res.renders.get("final"),
        v.get("real"),
        v.get("rendered"),
        f"{name} {res.status} ({base['features']})",
    )
    return out, table, fig


def not_refined(name: str, size, conf: RefineConf, status: str, reason: str, pose: Pose | None = None, real=None, exc_info=False):
    """The record, empty inlier table and figure of a query that was not refined: ``status`` 'skipped'
    (no initial pose) or 'failed' (bad input of this query); ``size`` (width, height) of the figure when
    there is no image to show (None: 640 × 480). A failed query with an initial pose keeps it."""

    from ..figures import refinement_figure

    log.warning(f"{name}: {status}: {reason}", exc_info=exc_info)
    out = {
        "query": name,
        "features": conf.features,
        "renderer": conf.renderer,
        "settings": conf_dict(conf),
        "status": status,
        "reason": reason,
        "iterations": [],
        "num_iterations": 0,
    }
    if pose is not None:
        out["initial_pose"] = out["pose"] = pose.to_record()
    w, h = size if size else (640, 480)
    fig = refinement_figure(
        real if real is not None else np.zeros((h, w, 3), np.uint8),
        None,
        None,
        None,
        None,
        f"{name} {status.upper()}: {reason}"[:90],
    )
    return out, _no_inliers(), fig


def _no_inliers():
    import pandas as pd

    return pd.DataFrame({c: np.zeros(0) for c in INLIER_COLUMNS})


def _features(name: str, conf: RefineConf):
    from .. import features

    return features.make(name, weights=conf.d2net_weights if name == "d2net" else None)


def make_refiner(mesh_path, conf: RefineConf, invsfm=None) -> Refiner:
    """``invsfm``: the invSfM renderer where ``conf.views`` names it (refpose.invsfm.load_renderer)."""
    from ..render import make_renderer

    return Refiner(make_renderer(conf.renderer, mesh_path), *_features(conf.features, conf), conf, invsfm)
