"""The model the baselines register against: the paper's "extended base model" — the reference model's
images and the extra day photos (the night queries' day photos among them) with their poses and 3D points
from the extended SfM model, sequence frames left out (refpose.sfm.reference.subset)."""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)


def write_baseline_model(reference_dir: Path, extended_dir: Path, extra: list[str], out: Path) -> dict:
    """Write the baseline model (COLMAP binary) to ``out``; return its statistics."""
    from ..sfm import mapping
    from ..sfm.base import read_model
    from ..sfm.reference import subset

    reference, extended = read_model(reference_dir), read_model(extended_dir)
    keep = mapping.registered_names(reference) | set(extra)
    model = subset(extended, keep)
    stats = {
        **mapping.model_stats(model),
        "reference_images": len(mapping.registered_names(reference)),
        "day_photos": len(mapping.registered_names(model) & set(extra)),
    }
    mapping.write_model(model, out)
    log.info(f"baseline model: {stats['images']} images ({stats['day_photos']} day photos), {stats['points']} points")
    return stats
