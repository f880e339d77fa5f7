"""The uncertainty estimates against the true errors (rules/gt.smk: gt_uncertainty): for each estimate
(estimator, sampling fraction and statistic: the median or the p90 of its spread), the fraction of the
accepted queries whose true error it bounds at 1×, 2× and 3×, in position, in rotation and in both, and
the Spearman correlation between estimate and true error. The tightest estimate and multiple that bound
both errors for at least 90 % of the queries is named: the one to report."""

from __future__ import annotations

import numpy as np

from ..poses import Pose
from .common import errors

MULTIPLES = (1, 2, 3)
STATS = ("median", "p90")
TARGET = 0.9


def estimates(table) -> dict[str, dict[str, tuple[float, float]]]:
    """{estimate name: {query: (position m, rotation deg)}} from uncertainty.parquet's rows with status
    ok; the name is ``<estimator>[_<fraction>]/<statistic>``, e.g. ``sampling_0.5/p90``."""
    from ..uncertainty import label

    out: dict = {}
    for row in table[table["status"] == "ok"].to_dict("records"):
        for stat in STATS:
            p, r = row[f"position_{stat}_m"], row[f"rotation_{stat}_deg"]
            if p is None or r is None or not (np.isfinite(p) and np.isfinite(r)):
                continue
            out.setdefault(f"{label(row)}/{stat}", {})[row["query"]] = (float(p), float(r))
    return out


def evaluate(table, refine_summary: dict, truth: dict[str, Pose]) -> tuple[dict, dict]:
    """(report, scatter points for refpose.figures.calibration_plot) over the accepted queries."""
    from scipy.stats import spearmanr

    accepted = [q for q, s in refine_summary["queries"].items() if s["status"] == "accepted"]
    refined = {q: Pose.from_record(refine_summary["queries"][q]["pose"]) for q in accepted}
    true = errors(refined, truth, accepted)
    report = {"n_accepted": len(accepted), "target_fraction": TARGET, "multiples": list(MULTIPLES), "estimates": {}}
    points = {}
    for name, est in sorted(estimates(table).items()):
        qs = [q for q in accepted if q in est and q in true]
        if not qs:
            continue
        e = np.array([est[q] for q in qs])
        t = np.array([true[q] for q in qs])
        rep = {"n": len(qs), "median_estimate_m": float(np.median(e[:, 0])), "median_estimate_deg": float(np.median(e[:, 1]))}
        for k in MULTIPLES:
            pos, rot = t[:, 0] <= k * e[:, 0], t[:, 1] <= k * e[:, 1]
            rep[f"bounds_position_{k}x"] = float(pos.mean())
            rep[f"bounds_rotation_{k}x"] = float(rot.mean())
            rep[f"bounds_both_{k}x"] = float((pos & rot).mean())
        for i, unit in ((0, "position"), (1, "rotation")):
            rho = spearmanr(e[:, i], t[:, i]).statistic if len(qs) > 2 and np.ptp(e[:, i]) > 0 else None
            rep[f"spearman_{unit}"] = None if rho is None or not np.isfinite(rho) else float(rho)
        report["estimates"][name] = rep
        points[name] = (e[:, 0], t[:, 0], e[:, 1], t[:, 1])
    report["reported"] = choose(report["estimates"], report["n_accepted"])
    return report, points


def choose(estimates: dict, n_accepted: int) -> dict | None:
    """The estimate and multiple that bound both true errors for at least TARGET of the accepted queries
    (and cover them all: an estimate missing for some queries does not qualify), the smallest multiple
    first, then the tightest (smallest median estimate times the multiple, in position)."""
    best = None
    for k in MULTIPLES:
        for name, rep in estimates.items():
            if rep["n"] < n_accepted or rep[f"bounds_both_{k}x"] < TARGET:
                continue
            size = k * rep["median_estimate_m"]
            if best is None or size < best["median_bound_m"]:
                best = {"estimate": name, "multiple": k, "bounds_both": rep[f"bounds_both_{k}x"], "median_bound_m": size}
        if best is not None:
            return best
    return None
