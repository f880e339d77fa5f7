"""Reproducible runs (config ``reproducible``): the same inputs give byte-identical outputs.

Measured on synthtown (docs/determinism.md): on several threads, COLMAP's incremental mapping and bundle
adjustment and Open3D's screened Poisson reconstruction sum in the order their threads finish, and
COLMAP's matcher on several threads matched a pair differently from run to run (tests/test_resume.py);
each run then differs a little, and every file downstream with it. COLMAP's feature extraction is made
deterministic on any number of threads instead (``refpose.sfm.features.extract`` numbers the images
before the extraction threads start; ``refpose.sfm.matching`` also seeds each pair's verification RANSAC),
as is the rest of the workflow (refpose's own stereo and fusion, the refinement, the uncertainty draws, the
evaluation, the packaging). So a reproducible run seeds COLMAP's random generator and runs the matching,
the mapping steps and Poisson on one thread; the jobs keep their ``threads`` for everything else.
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

SEED = 0  # COLMAP's random generator (pycolmap.set_random_seed) in every job that runs COLMAP
AUTO = "auto"


def resolve(setting, synthetic: bool) -> bool:
    """Whether a dataset's run is reproducible: ``setting`` is the config's ``reproducible`` (true, false
    or ``auto``: true for the synthetic presets, whose runs are measured against each other, false for a
    user's dataset, where the steps keep all their threads)."""
    if setting == AUTO:
        return bool(synthetic)
    if isinstance(setting, bool):
        return setting
    if setting in ("true", "false"):  # `snakemake --config reproducible=true` passes the string
        return setting == "true"
    raise ValueError(f"reproducible: expected true, false or {AUTO!r}, got {setting!r}")


def colmap_threads(threads: int, reproducible: bool) -> int:
    """The thread count for the steps that are deterministic on one thread only (COLMAP's matching, mapping,
    bundle adjustments, triangulation and vocabulary tree; Open3D's Poisson): 1 in a reproducible run, else
    ``threads``. Also seeds
    COLMAP's random generator (always: a seeded run is never worse), so call it before those steps."""
    import pycolmap

    pycolmap.set_random_seed(SEED)
    if reproducible and threads > 1:
        log.info(
            f"reproducible run: the steps that are deterministic on one thread only (matching, mapping, adjustment, Poisson) run on 1 of the job's {threads} threads"
        )
    return 1 if reproducible else max(1, int(threads))
