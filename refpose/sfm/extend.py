"""The extended base model: extra day images and sequence frames registered into the base model, then
the final adjustment with the base frames held fixed (the paper's "extended base model") or adjusted
with the new images and put back onto the base model's camera centres (``sfm.extend_base_poses``)."""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path

import pycolmap

from .. import io
from ..errors import InputError
from . import align, features, keypoints, mapping, matching, retrieval
from .conf import SfmConf

log = logging.getLogger(__name__)


def extend(
    images: Path,
    base_dir: Path,
    base_db: Path,
    out: Path,
    work: Path,
    conf: dict | None = None,
    extra: Path | None = None,
    sequences: Path | None = None,
    cameras: dict | None = None,
    threads: int = 1,
    base_given: bool = False,
    mapping_threads: int | None = None,
) -> dict:
    """Register the images of ``extra`` (extra_day_images.txt) and ``sequences`` (sequences.txt) into
    the base model (COLMAP binary in ``base_dir``, built from ``base_db``): each new image is matched
    against every base image, sequence frames also against their ``sequence_overlap`` successors (above
    ``exhaustive_max_images`` base images: against the most similar images by retrieval); COLMAP's
    mapper continues the base model with its frames fixed and triangulates the new points; the final
    adjustment holds the base frames (bit-identical poses) or, where ``conf.extension_adjusts_base``
    (``base_given``: the base model is a given ``base_model/``), adjusts them with the new images and
    maps the model back onto the base model's camera centres (:func:`align.realign_to_base`). Writes the
    model to ``out`` and its feature database (every model image's SIFT, for localizing further day
    photos against it) to ``work/database.db``, also when there is nothing to add; returns a report.
    ``conf``: the ``sfm`` settings (:class:`refpose.sfm.conf.SfmConf`'s keys). COLMAP's extraction and the
    keypoint adjustment run on ``threads`` threads, COLMAP's matching, mapping, adjustments and vocabulary tree on ``mapping_threads``
    (default ``threads``), as in :func:`refpose.sfm.base.build_base`."""
    t0 = time.perf_counter()
    mapping_threads = mapping_threads or threads
    conf = SfmConf.from_conf(conf)
    extra_names = io.read_image_list(extra) if extra else []
    seq = io.read_image_list(sequences) if sequences else []
    db_cameras = cameras or {}  # {name: pycolmap.Camera} of the new images whose intrinsics are known
    new = extra_names + seq
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    base = pycolmap.Reconstruction(str(base_dir))
    report = {"extra_day_images": len(extra_names), "sequence_frames": len(seq)}
    if not base_db.is_file():
        raise InputError("the base step's feature database is missing; run rule sfm_base again", base_db)
    shutil.copy(base_db, work / "database.db")
    if not new:
        rec = base
        report["base_poses"] = "fixed"
    else:
        log.info(f"extracting SIFT from {len(new)} new images")
        features.extract(work / "database.db", images, new, db_cameras or None, conf.sift(threads))
        base_names = [im.name for im in base.images.values() if im.has_pose]
        k = conf.sequence_overlap
        n_max = conf.exhaustive_max_images
        if len(base_names) <= n_max:
            pairs = [(n, b) for n in new for b in base_names]
        else:  # retrieval: the most similar images (base or new) of each new image
            pairs = retrieval.pairs(
                work / "database.db", work / "vocab_tree.bin", new, base_names + new, conf.retrieval_num_images, mapping_threads
            )
        pairs += [(seq[i], seq[j]) for i in range(len(seq)) for j in range(i + 1, min(len(seq), i + 1 + k))]
        how = "new x base" if len(base_names) <= n_max else "retrieval"
        report["matching"] = {"pairs": how, "num_pairs": len(pairs)}
        log.info(f"matching {len(pairs)} pairs ({how}, sequence neighbours)")
        matching.match_pairs(work / "database.db", pairs, work / "pairs.txt", mapping_threads)
        log.info("registering new images into the base model (base frames fixed)")
        try:
            rec, _ = mapping.incremental(
                work / "database.db",
                images,
                work / "models",
                refine_intrinsics=conf.refine_intrinsics,
                num_threads=mapping_threads,
                seed=None,
                input_path=base_dir,
                # not the database images the base step left out (unregistered, or
                # removed as alignment outliers): the base model is final
                image_names=base_names + new,
            )
        except mapping.NothingRegistered:
            raise InputError("COLMAP's mapper returned no model when continuing the base model", base_dir) from None
        # the same final adjustment as the base model's: the base frames held, or adjusted with the rest
        adjust_base = conf.extension_adjusts_base(base_given)
        held = set(base_names) if not adjust_base else set()
        base_frames = [im.frame_id for im in rec.images.values() if im.has_pose and im.name in held]
        report["final_adjustment"] = keypoints.final_adjustment(
            rec, work / "database.db", images, conf, conf.refine_intrinsics, mapping_threads, base_frames, threads
        )
        if adjust_base and report["final_adjustment"] is not None:
            report["base_poses"] = "adjusted"
            report["realignment"] = align.realign_to_base(rec, base, conf.align_max_error_m)
        else:
            # the base frames were held fixed (by the mapper, and by the final adjustment if any): write back
            # their exact values so they are bit-identical
            report["base_poses"] = "fixed"
            report["base_pose_roundoff_max"] = mapping.restore_poses(rec, base)
    reg = mapping.registered_names(rec)
    report["extra_registered"] = sum(n in reg for n in extra_names)
    report["extra_registered_fraction"] = report["extra_registered"] / len(extra_names) if extra_names else None
    report["sequence_registered"] = sum(n in reg for n in seq)
    report["unregistered"] = sorted(n for n in new if n not in reg)
    report["stats"] = mapping.model_stats(rec)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    mapping.write_model(rec, out)
    log.info(
        f"extended model: {report['extra_registered']}/{len(extra_names)} extra, "
        f"{report['sequence_registered']}/{len(seq)} sequence images registered"
    )
    return report
