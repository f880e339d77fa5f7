"""The refinement loop's noise floor (rules/gt.smk: gt_floor): every night query refined once more, started
at its TRUE pose, with the run's refine settings on the run's mesh. A loop that only converged would
leave such a pose where it is; where it ends is how far the mesh, its renderings and the matching move
a pose that is already right, the best the refinement can do on this mesh whatever the initial pose.
Set against the refinement from the initial poses (gt/refine.json), it tells a mesh-limited pose from
one the loop did not bring home.
"""

from __future__ import annotations

import logging
import time

from ..poses import Pose
from .common import errors, fraction, median, p90

log = logging.getLogger("refpose.gt")

# the floor target and the paper's finest threshold pair: the fractions within each, in floor.json
FLOOR_THRESHOLDS = ((0.01, 0.04), (0.1, 0.5))


def from_truth(init: dict, truth: dict[str, Pose]) -> dict:
    """The initial-pose record ``init`` (results/<ds>/initial/<query>.json) with its pose replaced by the
    query's true one (source "truth"); a query without a true pose keeps no pose, with the reason."""
    name = init["query"]
    if name not in truth:
        return {**init, "pose": None, "source": None, "reason": "no true pose in ground_truth/poses.txt"}
    return {**init, "pose": truth[name].to_record(), "source": "truth", "reason": None}


def refine_from_truth(inits: list[dict], images: list, truth: dict[str, Pose], mesh_path, conf, tiles=None, invsfm=None) -> dict:
    """{query: its refinement record} for the initial-pose records ``inits`` (with their ``images``, in
    order), each refined from its true pose with one renderer and one set of networks; a query whose
    refinement raises fails alone, with the reason (as in refpose.refine.run_batch)."""
    from ..refine.job import make_refiner, not_refined, query_job

    refiner, records = None, {}
    try:
        refiner = make_refiner(mesh_path, conf, tiles, invsfm)
    except Exception as e:  # query_job reports it for every query
        log.warning(f"mesh {mesh_path} could not be used ({type(e).__name__}: {e}); every query fails")
    t0 = time.perf_counter()
    for k, (init, image) in enumerate(zip(inits, images), 1):
        name = init["query"]
        try:
            rec, _, _ = query_job(from_truth(init, truth), image, mesh_path, conf, refiner, tiles, invsfm)
        except Exception as e:  # this query only
            rec = not_refined(name, None, conf, "failed", f"{type(e).__name__}: {e}", exc_info=True)[0]
        records[name] = rec
        log.info(f"[{k}/{len(inits)}] {name} from its true pose: {rec['status']} ({time.perf_counter() - t0:.0f} s so far)")
    return records


def _selected(rec: dict, key: str):
    sel = rec.get("selected_iteration")
    return rec["iterations"][sel - 1].get(key) if sel and rec.get("iterations") else None


def evaluate(records: dict[str, dict], truth: dict[str, Pose], refined: dict | None = None) -> dict:
    """floor.json from the refinements started at the true poses (``records``, {query: record}): where
    the accepted ones ended, measured from the truth (a failed query kept its pose, the true one, and
    counts as not reached). ``refined``: gt/refine.json, whose per-query errors (from the initial poses)
    stand beside each query's floor, with their ratio to it."""
    queries = list(records)
    accepted = [q for q in queries if records[q]["status"] == "accepted"]
    e = errors({q: Pose.from_record(records[q]["pose"]) for q in accepted}, truth, accepted)
    pos, rot = [v[0] for v in e.values()], [v[1] for v in e.values()]
    out = {
        "n_queries": len(queries),
        "n_with_true_pose": sum(1 for q in queries if q in truth),
        "n_accepted": len(accepted),
        "accepted_fraction": fraction(len(accepted), len(queries)),
        "position_error_median_m": median(pos),
        "position_error_p90_m": p90(pos),
        "position_error_max_m": max(pos, default=None),
        "rotation_error_median_deg": median(rot),
        "rotation_error_p90_deg": p90(rot),
        "rotation_error_max_deg": max(rot, default=None),
    }
    for m, d in FLOOR_THRESHOLDS:  # of all queries: one not accepted is not within
        out[f"within_{m:g}m_{d:g}deg"] = fraction(sum(1 for v in e.values() if v[0] <= m and v[1] <= d), len(queries))
    from_initial = (refined or {}).get("per_query", {})
    per_query = {}
    for q in queries:
        r = records[q]
        row = {
            "status": r["status"],
            "reason": r.get("reason"),
            "error_m_deg": list(e[q]) if q in e else None,
            "effective_inliers": _selected(r, "effective_inliers"),
            "selected_iteration": r.get("selected_iteration"),
            "rendered_fraction": r.get("rendered_fraction"),
        }
        ref = from_initial.get(q, {})
        if ref.get("status") == "accepted" and ref.get("error_m_deg") and q in e:
            row["refined_error_m_deg"] = ref["error_m_deg"]
            # how many floors away from the truth the refinement from the initial pose ended
            row["refined_over_floor"] = [_ratio(a, b) for a, b in zip(ref["error_m_deg"], e[q])]
        per_query[q] = row
    ratios = [r["refined_over_floor"] for r in per_query.values() if "refined_over_floor" in r]
    out["refined_over_floor_median"] = [median(r[i] for r in ratios if r[i] is not None) for i in (0, 1)] if ratios else None
    out["per_query"] = per_query
    return out


def _ratio(a: float, b: float):
    return round(a / b, 3) if b > 0 else None


def curves(floor: dict, refined: dict | None) -> dict:
    """The cumulative plot's curves (refpose.figures.cumulative_plot): the errors of the refinement from
    the initial poses (gt/refine.json; a query without a pose never reached) and from the true poses (a
    query not accepted never reached)."""
    inf = float("inf")
    out = {}
    if refined:
        rows = [r.get("error_m_deg") if r["status"] == "accepted" else None for r in refined["per_query"].values()]
        out["from the initial poses (refined, accepted)"] = (
            [r[0] if r else inf for r in rows],
            [r[1] if r else inf for r in rows],
        )
    rows = [r["error_m_deg"] for r in floor["per_query"].values()]
    out["from the true poses (the floor)"] = ([r[0] if r else inf for r in rows], [r[1] if r else inf for r in rows])
    return out
