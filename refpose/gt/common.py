"""Shared pieces of the ground-truth evaluations."""

from __future__ import annotations

import numpy as np

from ..poses import Pose, pose_difference

# metres: "within 10 cm of the true surface", the tolerance of gt/mesh.json (completeness_10cm,
# accuracy_beyond_10cm, the error map) and of gt/refine.json's mesh in each query's view
MESH_TOLERANCE_M = 0.10


def errors(est: dict[str, Pose], truth: dict[str, Pose], names) -> dict[str, tuple[float, float]]:
    """{name: (position error m, rotation error deg)} for the ``names`` that have an estimate."""
    return {n: pose_difference(est[n], truth[n]) for n in names if n in est}


def stat(values, fn, default=None):
    v = np.asarray(list(values), float)
    return float(fn(v)) if v.size else default


def median(values):
    return stat(values, np.median)


def p90(values):
    return stat(values, lambda v: np.percentile(v, 90))


def fraction(n: int, total: int):
    return n / total if total else None


def within(errs: dict[str, tuple[float, float]], names, pos_m: float, rot_deg: float):
    """Fraction of ``names`` whose error is within both thresholds (names without an estimate count
    as failures)."""
    names = list(names)
    ok = sum(1 for n in names if n in errs and errs[n][0] <= pos_m and errs[n][1] <= rot_deg)
    return fraction(ok, len(names))
