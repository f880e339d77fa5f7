"""One query's job: the refiner it needs, the refinement with its fallback configuration, and the
job's outputs (JSON record, inlier table, figure) — also when the query's input is bad."""

from __future__ import annotations

import functools
import logging

import numpy as np

from ..errors import InputError
from ..names import from_wildcard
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
    tiles=None,
    invsfm=None,
):
    """Refine one query; never raises for bad input of this query (missing or unreadable image, no
    initial pose, a mesh that does not load, nothing rendered): the result then has status 'failed'
    (or 'skipped' without an initial pose) and a reason. ``tiles``: render from the mesh's tiles,
    ``mesh_path`` their index (refpose.render.tiles). ``invsfm``: the invSfM renderer where
    ``conf.views`` names it (refpose.invsfm.load_renderer). Returns (json dict, inliers table (pandas), figure RGB)."""
    import pandas as pd

    from ..figures import refinement_figure
    from ..io import read_image

    base = {"query": name, "features": conf.features, "renderer": conf.renderer, "settings": conf_dict(conf)}
    if tiles is not None:  # a far limit or levels of detail change what is rendered: the record says which
        from ..render.tiles import TileSettings

        approx = TileSettings.of(tiles).approximations()
        if approx:
            base["rendering_approximations"] = approx

    def failed(reason, pose=None, real=None, exc_info=False):
        out = not_refined(name, (camera.width, camera.height), conf, "failed", reason, pose, real, exc_info)
        if "rendering_approximations" in base:  # it may have rendered before it failed
            out[0]["rendering_approximations"] = base["rendering_approximations"]
        return out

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
            renderer = make_renderer(conf.renderer, mesh_path, tiles=tiles)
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
    """(extractor, matcher) of the configuration ``name``, made once per process: the queries of a batch
    (and their fallback attempts) share the networks."""
    return _made_features(name, conf.d2net_weights if name == "d2net" else None)


@functools.lru_cache(maxsize=4)
def _made_features(name: str, weights):
    from .. import features

    return features.make(name, weights=weights)


def make_refiner(mesh_path, conf: RefineConf, tiles=None, invsfm=None) -> Refiner:
    """The renderer of ``mesh_path`` (or, with ``tiles`` (refpose.render.tiles.TileSettings), of the
    mesh's tiles, ``mesh_path`` then their index) and the networks of ``conf.features``; ``invsfm``: the
    invSfM renderer where ``conf.views`` names it (refpose.invsfm.load_renderer)."""
    from ..render import make_renderer

    return Refiner(make_renderer(conf.renderer, mesh_path, tiles=tiles), *_features(conf.features, conf), conf, invsfm)


def query_job(init: dict, image_path, mesh_path, conf: RefineConf, refiner: Refiner | None = None, tiles=None, invsfm=None):
    """One query's job from its initial-pose record (results/<ds>/initial/<query>.json): its record
    (with ``initial_source``), inlier table and figure. Bad intrinsics or no initial pose end the query
    here; everything else is run_query's. ``refiner``: one shared by the queries of a batch."""
    from .. import io

    name, cam = init["query"], init["camera"]
    size = (cam["width"], cam["height"]) if cam and cam["width"] > 0 and cam["height"] > 0 else None
    try:
        camera, why = io.camera_from_record(cam), None
    except InputError as e:  # bad intrinsics fail this query only
        camera, why = None, f"its line in queries_with_intrinsics.txt: {e}"
    if init["pose"] is None:  # no initial pose: this query is skipped, with the reason
        out, table, fig = not_refined(name, size, conf, "skipped", f"no initial pose: {init['reason']}")
    elif camera is None:
        out, table, fig = not_refined(name, size, conf, "failed", why, Pose.from_record(init["pose"]))
    else:
        log.info(f"{name}: features {conf.features}, renderer {conf.renderer}, initial pose from {init['source']}")
        out, table, fig = run_query(
            name, image_path, camera, Pose.from_record(init["pose"]), mesh_path, conf, refiner, tiles, invsfm
        )
    out["initial_source"] = init["source"]
    return out, table, fig


def write_query_outputs(out: dict, table, fig, json_path, inliers_path, figure_path) -> None:
    """A query's three outputs, each atomically; the record last: its presence means the query is done."""
    from .. import io

    with io.atomic_path(inliers_path) as tmp:
        table.to_parquet(tmp, index=False)
    io.write_image(figure_path, fig, quality=90)
    io.write_json(json_path, out)


def batch_file_names(wildcard: str) -> tuple[str, str, str]:
    """The names of a query's record, inlier table and figure in a batch's folder (rule refine_batch):
    those of rule refine_query's outputs."""
    return f"{wildcard}.json", f"{wildcard}_inliers.parquet", f"{wildcard}.jpg"


def run_batch(queries: list[dict], mesh_path, conf: RefineConf, out_dir, tiles=None, invsfm=None) -> dict:
    """Refine a batch of queries with one renderer and one set of networks (the mesh and the weights
    loaded once): ``queries``, each {"initial": record path, "image": image path, "wildcard": file stem},
    in order. Each query's outputs go to ``out_dir`` under :func:`batch_file_names`, the same contents as
    rule refine_query's. A query whose refinement raises ends failed with the reason; the batch goes on.
    A mesh that does not load fails every query as it fails a single one. Returns {wildcard: status}."""
    from .. import io
    from ..render import make_renderer

    refiner = None
    try:
        renderer = make_renderer(conf.renderer, mesh_path, tiles=tiles)
    except Exception as e:  # run_query reports it for each query, as in its own job
        log.warning(f"mesh {mesh_path} could not be used ({type(e).__name__}: {e}); every query of the batch fails")
    else:
        refiner = Refiner(renderer, *_features(conf.features, conf), conf, invsfm)  # a configuration error stops the job
    status = {}
    for q in queries:
        names = [f"{out_dir}/{n}" for n in batch_file_names(q["wildcard"])]
        try:
            init = io.read_json(q["initial"])
            out, table, fig = query_job(init, q["image"], mesh_path, conf, refiner, tiles, invsfm)
        except Exception as e:  # this query only
            out, table, fig = not_refined(
                from_wildcard(q["wildcard"]),
                None,
                conf,
                "failed",
                f"error in the batch job: {type(e).__name__}: {e}",
                exc_info=True,
            )
        write_query_outputs(out, table, fig, *names)
        status[q["wildcard"]] = out["status"]
    return status
