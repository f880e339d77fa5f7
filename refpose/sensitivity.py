"""How far off an initial pose may be for the refinement to still find the reference pose (the paper's
Fig. 14): a grid of rotation × position errors around the reference pose (the true pose on a dataset with
ground truth), ``trials`` random directions per cell, each start refined as rule refine_query refines
(refpose.refine.Refiner) but with the grid's own stop (``stop_position_m`` / ``stop_rotation_deg``),
success = ending within ``success_position_m`` and ``success_rotation_deg`` of the reference, after
iteration 1 and after the last.

One job per query and cell (rules/sensitivity.smk), so that a cluster spreads them; the draws are seeded
by the query, the cell and ``seed``: a job gives the same starts every time."""

from __future__ import annotations

import logging
import time
import zlib
from dataclasses import dataclass

import numpy as np

from .config import Section
from .poses import Pose, perturb, pose_difference

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SensitivityConf(Section):
    """The ``sensitivity`` config section (target ``snakemake sensitivity``, not in the default one)."""

    rotations_deg: tuple = (0, 5, 10, 20, 30)  # rotation errors of the starts (the paper's grid)
    positions_m: tuple = (0, 1, 2.5, 5, 10)  # camera-centre errors of the starts
    trials: int = 10  # random directions per cell (the paper used 50)
    queries: int = 4  # queries, chosen by `seed` among the dataset's
    seed: int = 0
    success_position_m: float = 0.25  # a start succeeds when it ends this close to the reference ...
    success_rotation_deg: float = 1.0  # ... and within this rotation
    # a start's refinement stops once an iteration moves the camera less than this and turns it less
    # than stop_rotation_deg (None: refine's stop_position_m / stop_rotation_deg, as refine_query): a
    # fifth of the success thresholds; a converged start goes on moving by the loop's noise, 1-2 cm,
    # which decides no success (docs/uncertainty.md)
    stop_position_m: float | None = 0.05
    stop_rotation_deg: float | None = 0.2
    # cells of one query per job: 1, one job per cell (rule sensitivity_cell), for a cluster to spread
    # (profiles/slurm sets it); more, rule sensitivity_batch runs them with the mesh, the networks and the
    # query's features loaded once (results unchanged): 25, a job per query, on one machine
    cells_per_job: int = 25


def cell_name(rotation_deg: float, position_m: float) -> str:
    """The wildcard of a grid cell: ``r10_p2.5`` (degrees, metres)."""
    return f"r{rotation_deg:g}_p{position_m:g}"


def parse_cell(name: str) -> tuple[float, float]:
    """Inverse of :func:`cell_name`."""
    r, p = name.split("_")
    if not (r.startswith("r") and p.startswith("p")):
        raise ValueError(f"not a sensitivity cell name: {name!r} (expected r<degrees>_p<metres>)")
    return float(r[1:]), float(p[1:])


def cells(conf: SensitivityConf) -> list[str]:
    return [cell_name(r, p) for r in conf.rotations_deg for p in conf.positions_m]


def choose_queries(names, conf: SensitivityConf) -> list[str]:
    """``conf.queries`` of ``names``, chosen by ``conf.seed`` (all of them when there are fewer), sorted."""
    names = sorted(names)
    if len(names) <= conf.queries:
        return names
    rng = np.random.default_rng(conf.seed)
    return sorted(rng.choice(names, size=conf.queries, replace=False).tolist())


def starts(reference: Pose, rotation_deg: float, position_m: float, trials: int, rng) -> list[Pose]:
    """``trials`` initial poses exactly ``position_m`` and ``rotation_deg`` from ``reference``, in random
    directions (refpose.poses.perturb). A cell without error has one start: directions do not matter."""
    if rotation_deg == 0 and position_m == 0:
        return [reference]
    return [perturb(reference, position_m, rotation_deg, rng) for _ in range(trials)]


def cell_rng(query: str, cell: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(query.encode()), zlib.crc32(cell.encode())])


def _within(pose: Pose | None, reference: Pose, conf: SensitivityConf) -> tuple[bool, float | None, float | None]:
    if pose is None:
        return False, None, None
    dp, dr = pose_difference(pose, reference)
    return bool(dp < conf.success_position_m and dr < conf.success_rotation_deg), dp, dr


def trial_record(result, start: Pose, reference: Pose, conf: SensitivityConf, min_effective_inliers: int) -> dict:
    """One start's outcome from its refpose.refine.RefineResult: the errors and the success after
    iteration 1 (its pose, with more than ``min_effective_inliers`` effective inliers) and after the
    last (the refinement's accepted pose)."""
    it1 = result.iterations[0] if result.iterations else {}
    p1 = Pose.from_record(it1["pose"]) if "pose" in it1 and it1.get("effective_inliers", 0) > min_effective_inliers else None
    ok1, dp1, dr1 = _within(p1, reference, conf)
    final = result.pose if result.status == "accepted" else None
    ok, dp, dr = _within(final, reference, conf)
    sp, sr = pose_difference(start, reference)
    return {
        "start_position_m": sp,
        "start_rotation_deg": sr,
        "status": result.status,
        "reason": result.reason,
        "iterations": len(result.iterations),
        "success_first": ok1,
        "success_last": ok,
        "first_position_m": dp1,
        "first_rotation_deg": dr1,
        "last_position_m": dp,
        "last_rotation_deg": dr,
    }


JOB_KEYS = ("cells_per_job",)  # how the cells are spread over jobs: no cell's result depends on them


def cell_settings(conf: dict) -> dict:
    """The ``sensitivity`` section without JOB_KEYS: what a cell's record depends on (the jobs' params, so
    that a new ``cells_per_job`` re-runs no cell)."""
    return {k: v for k, v in conf.items() if k not in JOB_KEYS}


def start_conf(refine, conf: SensitivityConf):
    """The refinement settings ``refine`` (refpose.refine.RefineConf) of a start: with the grid's own stop
    where ``conf`` sets one."""
    import dataclasses

    stop = {k: getattr(conf, k) for k in ("stop_position_m", "stop_rotation_deg") if getattr(conf, k) is not None}
    return dataclasses.replace(refine, **stop)


def run_cell(refiner, image, camera, reference: Pose, query: str, cell: str, conf: SensitivityConf, real=None) -> dict:
    """All starts of one cell for one query, refined with ``refiner`` (its conf: the refinement's);
    the image's features are extracted once (``real``: already extracted, by a job that runs several
    cells). A start whose refinement raises is a failed trial with its reason: one bad start never takes
    the cell down."""
    rotation, position = parse_cell(cell)
    rng = cell_rng(query, cell, conf.seed)
    t0 = time.perf_counter()
    real = refiner.extractor(image) if real is None else real
    trials, todo = [], starts(reference, rotation, position, conf.trials, rng)
    for k, start in enumerate(todo):
        t = time.perf_counter()
        try:
            res = refiner.refine(image, camera, start, real=real, verify=False)
            rec = trial_record(res, start, reference, conf, refiner.conf.min_effective_inliers)
        except Exception as e:  # noqa: BLE001 - recorded, the other starts go on
            rec = {"status": "failed", "reason": f"{type(e).__name__}: {e}", "success_first": False, "success_last": False}
        rec["seconds"] = round(time.perf_counter() - t, 3)
        trials.append(rec)
        log.info(
            f"{query} {cell} start {k + 1}/{len(todo)}: {rec['status']}, "
            f"success after iteration 1: {rec['success_first']}, after the last: {rec['success_last']} ({rec['seconds']:.1f} s)"
        )
    return {
        "query": query,
        "cell": cell,
        "rotation_deg": rotation,
        "position_m": position,
        "status": "ok",
        "trials": trials,
        "success_first": float(np.mean([t["success_first"] for t in trials])),
        "success_last": float(np.mean([t["success_last"] for t in trials])),
        "seconds": round(time.perf_counter() - t0, 3),
    }


def query_cells(inputs, params, cell_names: list[str], threads: int = 1) -> dict[str, dict]:
    """{cell: record} of one query's cells ``cell_names``, as rules sensitivity_cell and sensitivity_batch
    run them: ``inputs`` (the rules' input: ``initial``, ``mesh``, ``truth`` or ``refined``, the invSfM
    inputs) and ``params`` (``image``, ``conf``, ``refine``, ``invsfm``). The reference is the true pose
    where the dataset has it, else the accepted refined pose; without one every cell says why. The
    mesh, the networks and the query's features are loaded once for all the cells."""
    from . import io
    from .errors import InputError
    from .invsfm import job_renderer
    from .refine import RefineConf
    from .refine.job import make_refiner

    conf = SensitivityConf.from_conf(params.conf)
    rconf = start_conf(RefineConf.from_conf({**params.refine, "fallback_features": None, "num_threads": threads}), conf)
    init = io.read_json(inputs.initial)
    name = init["query"]
    reference, why = None, None
    if "truth" in inputs.keys():  # a dataset with ground truth: around the true pose
        reference = io.read_poses(inputs.truth).get(name)
        why = None if reference else f"{name} has no line in {inputs.truth}"
    else:  # around the reference pose, where the refinement accepted one
        rec = io.read_json(inputs.refined)
        if rec["status"] == "accepted":
            reference = Pose.from_record(rec["pose"])
        else:
            why = f"its refinement {rec['status']}: {rec['reason']}"
    try:
        camera = io.camera_from_record(init["camera"])
    except InputError as e:
        camera, why = None, f"its line in queries_with_intrinsics.txt: {e}"
    if reference is None or camera is None:
        return {c: no_reference(name, c, why) for c in cell_names}
    refiner = make_refiner(inputs.mesh, rconf, invsfm=job_renderer(rconf.views, inputs, params.invsfm))
    image = io.read_image(params.image)
    real = refiner.extractor(image)
    out = {}
    for k, c in enumerate(cell_names, 1):
        out[c] = run_cell(refiner, image, camera, reference, name, c, conf, real=real)
        if len(cell_names) > 1:
            log.info(
                f"{name}: cell {c} done ({k}/{len(cell_names)}), success after the last iteration {out[c]['success_last']:.0%}"
            )
    return out


def no_reference(query: str, cell: str, reason: str) -> dict:
    """The record of a cell whose query has no reference pose to start around."""
    rotation, position = parse_cell(cell)
    return {
        "query": query,
        "cell": cell,
        "rotation_deg": rotation,
        "position_m": position,
        "status": "no_reference",
        "reason": reason,
        "trials": [],
        "success_first": None,
        "success_last": None,
    }


TABLE_COLUMNS = ("query", "cell", "rotation_deg", "position_m", "trial", "status", "iterations", "success_first", "success_last")


def table(records: list[dict]):
    """One row per trial (query, cell, its errors and successes); a cell without a reference: one row."""
    import pandas as pd

    rows = []
    for r in records:
        base = {k: r[k] for k in ("query", "cell", "rotation_deg", "position_m")}
        if not r["trials"]:
            rows.append({**base, "trial": None, "status": r["status"]})
        for k, t in enumerate(r["trials"]):
            rows.append({**base, "trial": k, **t})
    t = pd.DataFrame(rows)
    for c in TABLE_COLUMNS:
        if c not in t:
            t[c] = None
    return t[[*TABLE_COLUMNS, *[c for c in t.columns if c not in TABLE_COLUMNS]]]


def summary(records: list[dict], conf: SensitivityConf) -> dict:
    """Success rates per cell (over the queries' trials) after iteration 1 and after the last, and the
    rates over the cells up to (5 m, 10°) and over the whole grid (the issue's targets)."""
    ok = [r for r in records if r["status"] == "ok"]
    grid = {}
    for when in ("first", "last"):
        m = np.full((len(conf.rotations_deg), len(conf.positions_m)), np.nan)
        for i, rot in enumerate(conf.rotations_deg):
            for j, pos in enumerate(conf.positions_m):
                s = [t[f"success_{when}"] for r in ok if r["rotation_deg"] == rot and r["position_m"] == pos for t in r["trials"]]
                m[i, j] = np.mean(s) if s else np.nan
        grid[when] = m

    def rate(when, max_rot, max_pos):
        s = [t[f"success_{when}"] for r in ok if r["rotation_deg"] <= max_rot and r["position_m"] <= max_pos for t in r["trials"]]
        return float(np.mean(s)) if s else None

    return {
        "queries": sorted({r["query"] for r in records}),
        "no_reference": sorted({r["query"] for r in records if r["status"] == "no_reference"}),
        "rotations_deg": list(conf.rotations_deg),
        "positions_m": list(conf.positions_m),
        "trials_per_cell": conf.trials,
        "success_position_m": conf.success_position_m,
        "success_rotation_deg": conf.success_rotation_deg,
        "success_first": [[None if np.isnan(v) else float(v) for v in row] for row in grid["first"]],
        "success_last": [[None if np.isnan(v) else float(v) for v in row] for row in grid["last"]],
        "within_5m_10deg": {"first": rate("first", 10, 5), "last": rate("last", 10, 5)},
        "within_10m_30deg": {"first": rate("first", 30, 10), "last": rate("last", 30, 10)},
        "seconds": float(sum(r.get("seconds", 0.0) for r in records)),
    }


def heatmaps(summary_: dict, path, title: str) -> None:
    """The success rates per cell after iteration 1 and after the last, side by side, annotated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rots, poss = summary_["rotations_deg"], summary_["positions_m"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4), constrained_layout=True)
    for ax, when, label in zip(axes, ("first", "last"), ("after iteration 1", "after the last iteration")):
        m = np.array([[np.nan if v is None else v for v in row] for row in summary_[f"success_{when}"]], float)
        im = ax.imshow(100 * m, cmap="RdYlGn", vmin=0, vmax=100, origin="lower", aspect="auto")
        for i in range(m.shape[0]):
            for j in range(m.shape[1]):
                ax.text(j, i, "–" if np.isnan(m[i, j]) else f"{100 * m[i, j]:.0f}", ha="center", va="center", fontsize=10)
        ax.set_xticks(range(len(poss)), [f"{p:g}" for p in poss])
        ax.set_yticks(range(len(rots)), [f"{r:g}" for r in rots])
        ax.set_xlabel("initial position error (m)")
        ax.set_ylabel("initial rotation error (°)")
        ax.set_title(label)
    fig.colorbar(
        im, ax=axes, label=f"% ending within {summary_['success_position_m']:g} m and {summary_['success_rotation_deg']:g}°"
    )
    fig.suptitle(title)
    from .io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
