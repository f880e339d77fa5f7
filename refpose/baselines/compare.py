"""The refined poses against the registration baselines (the paper's Fig. 7) and the initial poses (its
Fig. 4): one row per query with the position and rotation differences (DESIGN.md's formulas,
refpose.poses.pose_difference), NaN where either side has no pose."""

from __future__ import annotations

import numpy as np

from ..poses import Pose, pose_difference
from .conf import METHODS

# the compared pose of each column group, against the refined pose
OTHERS = (*METHODS, "initial")


def _pose(rec):
    return Pose.from_record(rec) if rec else None


def differences(refine_summary: dict, baselines: dict[str, dict]):
    """DataFrame, one row per query of ``refine_summary`` (refine_summary.json): ``query``,
    ``refined_status`` and, for each of ``sift``, ``learned`` (``baselines``: {method: summary}) and
    ``initial``, ``<other>_status`` (registered | failed; initial: ok | none), ``<other>_position_m`` and
    ``<other>_rotation_deg``: the difference between the refined pose (the kept pose where the
    refinement failed: filter on refined_status) and that pose."""
    import pandas as pd

    rows = []
    for q, s in refine_summary["queries"].items():
        refined = _pose(s.get("pose"))
        row = {"query": q, "refined_status": s["status"]}
        others = {m: baselines.get(m, {}).get("queries", {}).get(q) for m in METHODS}
        for m in OTHERS:
            if m == "initial":
                pose, status = _pose(s.get("initial_pose")), "ok" if s.get("initial_pose") else "none"
            else:
                r = others[m]
                pose, status = (_pose(r.get("pose")) if r else None), (r["status"] if r else "missing")
            d = pose_difference(refined, pose) if refined is not None and pose is not None else (np.nan, np.nan)
            row.update({f"{m}_status": status, f"{m}_position_m": float(d[0]), f"{m}_rotation_deg": float(d[1])})
        rows.append(row)
    cols = ["query", "refined_status"] + [f"{m}_{k}" for m in OTHERS for k in ("status", "position_m", "rotation_deg")]
    return pd.DataFrame(rows, columns=cols)


def curves(table, accepted_only: bool = True) -> dict:
    """{label: (position differences, rotation differences)} for the cumulative plot: over the accepted
    refined poses (all queries with ``accepted_only=False``); a baseline that failed a query counts as NaN
    there (never within any threshold)."""
    t = table[table["refined_status"] == "accepted"] if accepted_only else table
    return {f"refined vs {m}": (t[f"{m}_position_m"].to_numpy(float), t[f"{m}_rotation_deg"].to_numpy(float)) for m in OTHERS}


def summary(table) -> dict:
    """Medians and fractions of the differences over the accepted refined poses, per compared pose."""
    t = table[table["refined_status"] == "accepted"]
    out = {"n_queries": int(len(table)), "n_accepted": int(len(t))}
    for m in OTHERS:
        p, r = t[f"{m}_position_m"].to_numpy(float), t[f"{m}_rotation_deg"].to_numpy(float)
        ok = np.isfinite(p) & np.isfinite(r)
        out[m] = {
            "n_with_pose": int(ok.sum()),
            "position_median_m": float(np.median(p[ok])) if ok.any() else None,
            "rotation_median_deg": float(np.median(r[ok])) if ok.any() else None,
            "within_0.25m_2deg": float(np.mean(ok & (p <= 0.25) & (r <= 2))) if len(t) else None,
        }
    return out
