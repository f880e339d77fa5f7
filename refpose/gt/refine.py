"""Accuracy of the refined poses against the true poses (rules/gt.smk: gt_refine)."""

from __future__ import annotations

import numpy as np

from ..poses import Pose
from .common import MESH_TOLERANCE_M, errors, fraction, median, p90, within

THRESHOLDS = ((0.25, 1.0), (0.25, 2.0), (0.5, 5.0), (5.0, 10.0))


def evaluate(summary: dict, refined: dict[str, Pose], truth: dict[str, Pose]) -> dict:
    """Over all night queries of ``summary`` (refine_summary.json); a failed query counts with the
    pose it kept (its initial one); a query without any pose counts as outside every threshold."""
    queries = list(summary["queries"])
    initial = {q: Pose.from_record(s["initial_pose"]) for q, s in summary["queries"].items() if s.get("initial_pose")}
    e0 = errors(initial, truth, queries)
    e1 = errors(refined, truth, queries)
    accepted = [q for q in queries if summary["queries"][q]["status"] == "accepted"]
    improved = [q for q in e0 if q in e1 and e1[q][0] < e0[q][0] and e1[q][1] < e0[q][1]]
    out = {
        "n_queries": len(queries),
        "n_accepted": len(accepted),
        "n_without_pose": len(queries) - len(e1),
        "accepted_fraction": fraction(len(accepted), len(queries)),
        "initial_position_error_median_m": median(v[0] for v in e0.values()),
        "initial_rotation_error_median_deg": median(v[1] for v in e0.values()),
        "position_error_median_m": median(v[0] for v in e1.values()),
        "position_error_p90_m": p90(v[0] for v in e1.values()),
        "rotation_error_median_deg": median(v[1] for v in e1.values()),
        "rotation_error_p90_deg": p90(v[1] for v in e1.values()),
        "accepted_position_error_median_m": median(e1[q][0] for q in accepted if q in e1),
        "accepted_rotation_error_median_deg": median(e1[q][1] for q in accepted if q in e1),
    }
    for pos, rot in THRESHOLDS:
        out[f"within_{pos:g}m_{rot:g}deg"] = within(e1, queries, pos, rot)
        out[f"initial_within_{pos:g}m_{rot:g}deg"] = within(e0, queries, pos, rot)
    out["improved_fraction"] = fraction(len(improved), len(queries))
    out["per_query"] = {
        q: {"status": summary["queries"][q]["status"], "initial_error_m_deg": e0.get(q), "error_m_deg": e1.get(q)}
        for q in queries
    }
    # accepted poses that are wrong (false accepts) and failed queries whose pose was right
    out["accepted_but_outside_0.5m_5deg"] = sorted(q for q in accepted if q in e1 and not (e1[q][0] <= 0.5 and e1[q][1] <= 5))
    return out


def mesh_in_view(mesh_renderer, truth_renderer, camera, pose: Pose, tolerance: float = MESH_TOLERANCE_M) -> dict:
    """What the reconstructed mesh gives a query seen from its true ``pose``, against the true surface:
    ``rendered_fraction`` (pixels with mesh depth), ``true_surface_fraction`` (pixels with a true surface),
    ``complete_within`` (of the true-surface pixels, those whose mesh depth lies within ``tolerance``
    metres of the true surface along the pixel's ray) and ``accurate_within`` (of the mesh pixels, those
    within ``tolerance`` of the true surface). Renderers: refpose.render's (``render(camera, pose)`` ->
    colour, z-depth with NaN where no surface)."""
    from ..cameras import pixel_grid, pixel_rays

    _, dm = mesh_renderer.render(camera, pose)
    _, dt = truth_renderer.render(camera, pose)
    ray_length = np.linalg.norm(pixel_rays(camera, pixel_grid(camera.width, camera.height)), axis=1).reshape(dm.shape)
    mesh, true = np.isfinite(dm), np.isfinite(dt)
    close = mesh & true
    close[close] = np.abs(dm[close] - dt[close]) * ray_length[close] <= tolerance
    return {
        "rendered_fraction": float(mesh.mean()),
        "true_surface_fraction": float(true.mean()),
        "complete_within": float(close.sum() / true.sum()) if true.any() else None,
        "accurate_within": float(close.sum() / mesh.sum()) if mesh.any() else None,
        "tolerance_m": tolerance,
    }


def add_mesh_in_view(report: dict, summary: dict, in_view: dict[str, dict]) -> dict:
    """``report`` (:func:`evaluate`'s) with each query's mesh coverage: the refinement record's
    ``rendered_fraction`` at the final pose, and ``mesh_at_true_pose`` (:func:`mesh_in_view`); with the
    medians over the queries."""
    for q, r in report["per_query"].items():
        r["rendered_fraction"] = summary["queries"][q].get("rendered_fraction")
        if q in in_view:
            r["mesh_at_true_pose"] = in_view[q]
    for key in ("rendered_fraction", "complete_within", "accurate_within"):
        report[f"mesh_at_true_pose_{key}_median"] = median(v[key] for v in in_view.values() if v[key] is not None)
    return report
