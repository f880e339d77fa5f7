"""The collection of the per-query results into the refined poses and the refinement summary."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..poses import Pose


def collect(json_paths) -> tuple[dict, dict]:
    """The refined pose of every query from its refine/<query>.json (the initial pose where it failed)
    and a summary: status, reason, iterations and seconds per query."""
    poses, queries = {}, {}
    for p in json_paths:
        r = json.loads(Path(p).read_text())
        q = r["query"]
        if r.get("pose"):
            poses[q] = Pose.from_record(r["pose"])
        its = r.get("iterations", [])
        sel = r.get("selected_iteration")
        totals = [i["seconds"]["total"] for i in its if "total" in i.get("seconds", {})]
        queries[q] = {
            "status": r["status"],
            "reason": r["reason"],
            "initial_source": r.get("initial_source"),
            "initial_pose": r.get("initial_pose"),
            "pose": r.get("pose"),
            "iterations": len(its),
            "selected_iteration": sel,
            "effective_inliers": its[sel - 1 if sel else -1].get("effective_inliers") if its else None,
            "seconds_per_iteration": float(np.median(totals)) if totals else None,
            "rendered_fraction": r.get("rendered_fraction"),  # of the view, at the final pose
        }
        if r.get("rendering_approximations"):  # a far limit or levels of detail (refine.tile_far_m, tile_lod_px)
            queries[q]["rendering_approximations"] = r["rendering_approximations"]
    n_acc = sum(s["status"] == "accepted" for s in queries.values())
    n_skip = sum(s["status"] == "skipped" for s in queries.values())
    summary = {
        "n_queries": len(queries),
        "accepted": n_acc,
        "failed": len(queries) - n_acc - n_skip,
        "skipped": n_skip,
        "kept_initial": sum(s["status"] != "accepted" and s["pose"] is not None for s in queries.values()),
        "without_pose": sum(s["pose"] is None for s in queries.values()),
        "queries": queries,
    }
    return poses, summary


def check_some_accepted(summary: dict) -> None:
    """RefposeError when no query of a non-empty ``summary`` was accepted, naming the most common reason
    (a bad mesh, wrong intrinsics or far-off initial poses fail every query alike)."""
    from collections import Counter

    from ..errors import RefposeError

    if not summary["n_queries"] or summary["accepted"]:
        return
    reasons = Counter(s["reason"].split(":")[0] for s in summary["queries"].values())
    raise RefposeError(
        f"no query was accepted ({summary['failed']} failed, {summary['skipped']} skipped); the most common reason: "
        f"{reasons.most_common(1)[0][0]!r}. Check the mesh (mesh/stats.json), the initial poses (initial_report.json) "
        "and the refine settings; per query: refine/<query>.json"
    )
