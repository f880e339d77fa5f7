"""Incremental mapping with pycolmap; the largest model is kept and the rest is reported."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from .. import io
from ..errors import RefposeError


class NothingRegistered(RefposeError):
    pass


def incremental(
    database: Path,
    images: Path,
    workdir: Path,
    refine_intrinsics: bool = False,
    num_threads: int = 2,
    seed: int | None = 0,
    input_path: Path | None = None,
    image_names: list[str] | None = None,
):
    """Run COLMAP's incremental mapper; return (largest reconstruction, {model index: size}).
    With ``input_path`` it continues that model with its frames fixed; ``image_names`` restricts it to
    those images of the database."""
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = num_threads
    if seed is not None:
        opts.random_seed = seed
    opts.ba_refine_focal_length = refine_intrinsics
    opts.ba_refine_extra_params = refine_intrinsics
    opts.ba_refine_principal_point = False
    if input_path is not None:
        opts.fix_existing_frames = True
    if image_names:
        opts.image_names = list(image_names)
    workdir.mkdir(parents=True, exist_ok=True)
    recs = pycolmap.incremental_mapping(
        database, images, workdir, options=opts, input_path="" if input_path is None else str(input_path)
    )
    sizes = {int(k): r.num_reg_images() for k, r in recs.items()}
    if not recs:
        raise NothingRegistered(
            f"COLMAP's mapper registered no images (database {database}); too few matches between the images?"
        )
    best = max(recs.values(), key=lambda r: r.num_reg_images())
    return best, sizes


def write_model(rec, out: Path) -> None:
    """Write ``rec`` as a COLMAP binary model to the folder ``out``, atomically (refpose.io.atomic_dir)."""
    with io.atomic_dir(out) as tmp:
        rec.write_binary(str(tmp))


def pose_param_difference(a, b) -> float:
    """Largest absolute difference of the pose parameters (quaternion, translation) of two registered
    pycolmap images (0.0 when bit-identical)."""
    return float(np.abs(np.asarray(a.cam_from_world().params) - np.asarray(b.cam_from_world().params)).max())


def restore_poses(rec, source) -> float:
    """Give each registered image of ``source`` its exact pose from ``source`` in ``rec`` (frames held
    fixed by COLMAP still pick up ~1e-15 of round-off from its rig/frame composition); return the
    largest round-off undone. An image of ``source`` without a pose in ``rec`` is an error."""
    roundoff = 0.0
    for im in source.images.values():
        if not im.has_pose:
            continue
        other = rec.find_image_with_name(im.name)
        if other is None or not other.has_pose:
            raise RefposeError(f"image {im.name!r} lost its pose (it was to be held fixed)")
        roundoff = max(roundoff, pose_param_difference(im, other))
        rec.frames[other.frame_id].rig_from_world = source.frames[im.frame_id].rig_from_world
    return roundoff


def registered_names(rec) -> set[str]:
    return {im.name for im in rec.images.values() if im.has_pose}


def model_stats(rec) -> dict:
    return {
        "images": int(rec.num_reg_images()),
        "points": int(rec.num_points3D()),
        "observations": int(rec.compute_num_observations()),
        "mean_track_length": float(rec.compute_mean_track_length()) if rec.num_points3D() else 0.0,
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()) if rec.num_points3D() else 0.0,
    }
