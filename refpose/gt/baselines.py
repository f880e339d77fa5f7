"""The registration baselines and the refined poses against the true poses, on the same queries
(rules/gt.smk: gt_baselines): registered fraction, position and rotation error (median, p90 over the
registered queries) and the fractions within (0.25 m, 2°), (0.5 m, 5°), (5 m, 10°) over all queries (a
query without a pose counts as outside)."""

from __future__ import annotations

from ..poses import Pose
from .common import errors, fraction, median, p90, within

THRESHOLDS = ((0.25, 2.0), (0.5, 5.0), (5.0, 10.0))


def evaluate(refine_summary: dict, baselines: dict[str, dict], truth: dict[str, Pose]) -> dict:
    """``refine_summary``: refine_summary.json (a refined pose counts when accepted); ``baselines``:
    {method: <method>_summary.json} (a pose counts when registered). Also, per baseline, the median errors
    of it and of the refined poses on the queries both registered (a baseline's medians are over the
    queries it could register, often the easy ones)."""
    queries = list(refine_summary["queries"])
    poses = {
        "refined": {q: Pose.from_record(s["pose"]) for q, s in refine_summary["queries"].items() if s["status"] == "accepted"}
    }
    for m, summ in baselines.items():
        poses[m] = {q: Pose.from_record(r["pose"]) for q, r in summ["queries"].items() if r["status"] == "registered"}
    out = {"n_queries": len(queries), "thresholds": [list(t) for t in THRESHOLDS], "methods": {}}
    for m, est in poses.items():
        e = errors(est, truth, queries)
        rep = {
            "registered": len(e),
            "registered_fraction": fraction(len(e), len(queries)),
            "position_error_median_m": median(v[0] for v in e.values()),
            "position_error_p90_m": p90(v[0] for v in e.values()),
            "rotation_error_median_deg": median(v[1] for v in e.values()),
            "rotation_error_p90_deg": p90(v[1] for v in e.values()),
        }
        for pos, rot in THRESHOLDS:
            rep[f"within_{pos:g}m_{rot:g}deg"] = within(e, queries, pos, rot)
        rep["per_query_error_m_deg"] = {q: e.get(q) for q in queries}
        out["methods"][m] = rep
    # on the queries each baseline registered (its easy ones), the refined poses' errors there too
    e_ref = errors(poses["refined"], truth, queries)
    out["on_the_baselines_queries"] = {}
    for m in baselines:
        common = [q for q in queries if q in poses[m] and q in e_ref]
        e_m = errors(poses[m], truth, common)
        out["on_the_baselines_queries"][m] = {
            "n": len(common),
            **{
                f"{who}_{what}_median_{unit}": median(e[q][i] for q in common)
                for who, e in ((m, e_m), ("refined", e_ref))
                for i, what, unit in ((0, "position_error", "m"), (1, "rotation_error", "deg"))
            },
        }
    ref = out["methods"]["refined"]
    out["refined_beats"] = {
        m: {
            k: _better(ref[k], out["methods"][m][k], lower=not k.startswith("within"))
            for k in ("position_error_median_m", "rotation_error_median_deg", "within_0.25m_2deg")
        }
        for m in baselines
    }
    return out


def _better(a, b, lower: bool):
    if a is None:
        return False
    if b is None:
        return True
    return a < b if lower else a > b
