"""SIFT features in a COLMAP database, with the dataset's cameras."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import pycolmap

from ..errors import InputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SiftConf:
    """COLMAP's SIFT extraction (the workflow's: :meth:`refpose.sfm.conf.SfmConf.sift`)."""

    max_num_features: int = 2048
    max_image_size: int = 1600
    num_threads: int = 2


def extract(database: Path, images: Path, names: list[str], cameras: dict | None = None, conf: SiftConf = SiftConf()) -> None:
    """Extract SIFT (CPU) for ``names`` into ``database``. With ``cameras`` ({name: pycolmap.Camera},
    e.g. from db_intrinsics.txt) every image gets its known camera (prior focal length); otherwise
    one camera per image is guessed from EXIF by COLMAP. ``names`` must not be empty: pycolmap reads no
    names as "every image in the folder", which would put the night queries into the model."""
    if not names:
        raise InputError("no image names to extract features from (an empty list would make COLMAP take every image)", images)
    for n in names:
        if not (images / n).is_file():
            raise InputError(f"image {n!r} not found", images / n)
    # the images first, on one thread and in the order of ``names``: the extraction threads then only fill in
    # their features, so the image and camera ids do not depend on which thread finishes first, and the
    # database is the same on any number of threads (docs/determinism.md)
    pycolmap.Database.open(str(database)).close()
    pycolmap.import_images(database, images, camera_mode=pycolmap.CameraMode.PER_IMAGE, image_names=list(names))
    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = conf.num_threads
    opts.max_image_size = conf.max_image_size
    opts.sift.max_num_features = conf.max_num_features
    pycolmap.extract_features(
        database,
        images,
        image_names=list(names),
        camera_mode=pycolmap.CameraMode.PER_IMAGE,
        extraction_options=opts,
        device=pycolmap.Device.cpu,
    )
    db = pycolmap.Database.open(str(database))
    try:
        found = {im.name: im for im in db.read_all_images()}
        unreadable = [n for n in names if n not in found]
        if unreadable:
            raise InputError(
                f"COLMAP could not read {len(unreadable)} image(s), e.g. {unreadable[0]!r} (corrupt or not an image)",
                images / unreadable[0],
            )
        for n in names:
            if db.num_keypoints_for_image(found[n].image_id) == 0:
                log.warning(f"no SIFT features in {n}")
        if cameras:
            for n in names:
                if n not in cameras:
                    continue
                cam = db.read_camera(found[n].camera_id)
                k = cameras[n]
                cam.model, cam.width, cam.height, cam.params = k.model, k.width, k.height, k.params
                cam.has_prior_focal_length = True
                db.update_camera(cam)
    finally:
        db.close()


def compact(database: Path) -> None:
    """Rewrite the SQLite file of ``database`` from its content (VACUUM): the extraction threads wrote its
    rows in the order they finished, which leaves the same tables in a different page layout; rewritten,
    the file depends on the content only, so two runs give the same bytes (tests/test_resume.py). Run once
    the file is final: :mod:`refpose.sfm.matching` does, after the last write of the SfM steps."""
    import sqlite3

    con = sqlite3.connect(str(database))
    try:
        con.execute("VACUUM")
    finally:
        con.close()
