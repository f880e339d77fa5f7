"""The base SfM model: an existing COLMAP model of the database images, or one built from them."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import pycolmap

from ..dataset import load_dataset
from ..errors import InputError
from . import align, features, mapping, matching


def load_model(path: Path, images: Path):
    """Read a COLMAP model (text or binary) and check that every image it names is in ``images``."""
    try:
        rec = pycolmap.Reconstruction(str(path))
    except Exception as e:  # pycolmap raises plain exceptions for unreadable models
        raise InputError(f"not a readable COLMAP model (cameras/images/points3D .bin or .txt): {e}", path) from None
    missing = sorted(im.name for im in rec.images.values() if not (images / im.name).is_file())
    if missing:
        raise InputError(f"{len(missing)} image(s) of the model are not in images/, e.g. {missing[0]!r}", path)
    return rec


def build_base(root: Path, out: Path, work: Path, conf: dict) -> dict:
    """Write the base model (COLMAP binary) to ``out``; return the report written beside it."""
    t0 = time.perf_counter()
    ds = load_dataset(root)
    report = {"source": None}
    if ds.has_base_model:
        rec = load_model(root / "base_model", ds.images)
        report["source"] = "base_model/"
        unregistered = sorted(set(ds.db) - mapping.registered_names(rec)) if ds.db else []
    else:
        if work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True)
        sift = features.SiftConf(max_num_features=conf.get("max_num_features", 4096), num_threads=conf.get("num_threads", 2))
        print(f"[sfm] extracting SIFT from {len(ds.db)} database images", flush=True)
        features.extract(work / "database.db", ds.images, ds.db, ds.db_cameras or None, sift)
        n_max = conf.get("exhaustive_max_images", 150)
        if len(ds.db) > n_max:
            raise InputError(f"{len(ds.db)} database images exceed sfm.exhaustive_max_images={n_max}; pairs for larger sets (retrieval) are not implemented yet — raise the limit to match exhaustively", root / "db_images.txt")
        print(f"[sfm] exhaustive matching of {len(ds.db) * (len(ds.db) - 1) // 2} pairs", flush=True)
        matching.match_exhaustive(work / "database.db", sift.num_threads)
        print("[sfm] incremental mapping", flush=True)
        rec, sizes = mapping.incremental(work / "database.db", ds.images, work / "models",
                                         refine_intrinsics=conf.get("refine_intrinsics", False) or not ds.db_cameras,
                                         num_threads=sift.num_threads)
        report["source"] = "built from db_images.txt"
        report["models"] = sizes
        if ds.scale_reference:
            report["alignment"] = align.align_to_centres(rec, ds.scale_reference, conf.get("align_max_error_m", 0.5),
                                                         source=str(root / "scale_reference.txt"))
            removed = report["alignment"]["outliers"] if conf.get("remove_alignment_outliers", True) else []
            for name in removed:
                # an image registered metres away from where it was taken: wrongly registered (e.g. on
                # a repeated facade); its points are dropped with it (tracks shorter than 2 vanish)
                rec.deregister_frame(rec.find_image_with_name(name).frame_id)
            report["removed_alignment_outliers"] = removed
            if removed:
                print(f"[sfm] removed {len(removed)} image(s) whose centre is off their known position: {', '.join(removed)}", flush=True)
        else:
            report["alignment"] = None
            print("[sfm] warning: no scale_reference.txt; the model keeps COLMAP's arbitrary scale and gauge", flush=True)
        unregistered = sorted(set(ds.db) - mapping.registered_names(rec))
    report["db_images"] = len(ds.db)
    report["registered"] = int(rec.num_reg_images())
    report["registered_fraction"] = rec.num_reg_images() / len(ds.db) if ds.db else None
    report["unregistered"] = unregistered
    report["stats"] = mapping.model_stats(rec)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    mapping.write_model(rec, out)
    print(f"[sfm] base model: {report['registered']} images registered, {len(unregistered)} not; {report['stats']['points']} points", flush=True)
    return report
