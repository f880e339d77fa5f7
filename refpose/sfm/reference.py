"""The published reference model: the extended model restricted to the database images (the paper's
"extended reference SfM model"), and the statistics of all three models."""

from __future__ import annotations

import logging

import numpy as np
import pycolmap

from ..poses import pose_difference, reconstruction_poses
from . import mapping

log = logging.getLogger(__name__)


def subset(rec, keep: set[str], min_track_length: int = 2):
    """A new reconstruction with only the registered images named in ``keep``: their cameras and poses
    (copied exactly), their keypoints, and the 3D points that keep at least ``min_track_length``
    observations in them (tracks cut to the kept images). Image and camera ids are preserved."""
    out = pycolmap.Reconstruction()
    images = [im for im in rec.images.values() if im.has_pose and im.name in keep]
    for cid in sorted({im.camera_id for im in images}):
        out.add_camera_with_trivial_rig(rec.cameras[cid])
    for im in sorted(images, key=lambda i: i.image_id):
        pts = pycolmap.Point2DList([pycolmap.Point2D(p.xy) for p in im.points2D])
        new = pycolmap.Image(name=im.name, points2D=pts, camera_id=im.camera_id, image_id=im.image_id)
        out.add_image_with_trivial_frame(new, im.cam_from_world())
    kept_ids = {im.image_id for im in images}
    for p in rec.points3D.values():
        els = [e for e in p.track.elements if e.image_id in kept_ids]
        if len(els) < min_track_length:
            continue
        out.add_point3D(p.xyz, pycolmap.Track(els), p.color)
    out.update_point_3d_errors()
    return out


def kinds(rec, db: set[str], extra: set[str], sequences: set[str]) -> dict:
    reg = mapping.registered_names(rec)
    return {
        "db": len(reg & db),
        "extra": len(reg & extra),
        "sequence": len(reg & sequences),
        "other": len(reg - db - extra - sequences),
    }


def max_pose_difference(a, b, names) -> float:
    """The largest absolute difference of pose parameters (quaternion, translation) of ``names``
    between two reconstructions (0.0 when bit-identical)."""
    return max((mapping.pose_param_difference(a.find_image_with_name(n), b.find_image_with_name(n)) for n in names), default=0.0)


def write_reference(base_dir, extended_dir, out, stats_path, db=None, extra=(), sequences=(), base_poses="fixed") -> dict:
    """Write the reference model (COLMAP binary): the extended model restricted to the database images
    ``db`` (names; all images of the base model when None), and ``stats.json`` for the base, extended and
    reference models. ``base_poses`` (the extension report's): ``fixed``, the extension held the base
    frames, and the database images must have kept their poses bit for bit; ``adjusted``, the extension
    adjusted them, and the stats say how far their centres moved from the base model's."""
    from .. import io
    from ..errors import RefposeError

    base = pycolmap.Reconstruction(str(base_dir))
    extended = pycolmap.Reconstruction(str(extended_dir))
    db = set(db) if db else {im.name for im in base.images.values()}
    ref = subset(extended, db)
    common = mapping.registered_names(ref) & mapping.registered_names(base)
    moved = max_pose_difference(base, ref, common)
    if base_poses == "fixed" and moved != 0.0:
        raise RefposeError(
            f"database poses differ between the base and the reference model (by up to {moved:g}); the extension must keep them fixed"
        )
    groups = (db, set(extra), set(sequences))
    stats = {
        name: {**mapping.model_stats(r), "registered_by_kind": kinds(r, *groups)}
        for name, r in (("base", base), ("extended", extended), ("reference", ref))
    }
    stats["reference"]["db_poses"] = base_poses
    stats["reference"]["db_pose_max_difference_from_base"] = moved
    if base_poses == "adjusted":
        a, b = reconstruction_poses(base), reconstruction_poses(ref)
        shift = [pose_difference(a[n], b[n])[0] for n in sorted(common)]
        stats["reference"]["db_centre_shift_from_base_median_m"] = float(np.median(shift)) if shift else 0.0
        stats["reference"]["db_centre_shift_from_base_max_m"] = max(shift, default=0.0)
    mapping.write_model(ref, out)
    io.write_json(stats_path, stats)
    log.info(
        f"reference model: {stats['reference']['images']} database images, {stats['reference']['points']} points "
        f"(extended: {stats['extended']['images']} images, {stats['extended']['points']} points)"
    )
    return stats
