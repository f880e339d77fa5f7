"""Matching image pairs with COLMAP's SIFT matcher and geometric verification.

The verification's RANSAC is seeded (:data:`refpose.reproducible.SEED`) for every pair: unseeded, each
thread draws from its own random generator. The matching itself is not deterministic on several threads
(tests/test_resume.py found one pair's matches different between two runs on 2), so a reproducible run
matches on one (docs/determinism.md)."""

from __future__ import annotations

from pathlib import Path

import pycolmap

from .features import compact


def match_exhaustive(database: Path, num_threads: int = 2) -> None:
    opts = pycolmap.FeatureMatchingOptions()
    opts.num_threads = num_threads
    pycolmap.match_exhaustive(database, matching_options=opts, verification_options=_verification(), device=pycolmap.Device.cpu)
    compact(database)  # the database's last write: its file from its content (the extraction's thread order)


def match_pairs(database: Path, pairs: list[tuple[str, str]], pairs_file: Path, num_threads: int = 2) -> None:
    """Match the given image pairs (names), e.g. from retrieval or covisibility."""
    pairs_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    opts = pycolmap.FeatureMatchingOptions()
    opts.num_threads = num_threads
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(pairs_file)
    pycolmap.match_image_pairs(
        database, matching_options=opts, pairing_options=pairing, verification_options=_verification(), device=pycolmap.Device.cpu
    )
    compact(database)  # as in match_exhaustive


def _verification() -> pycolmap.TwoViewGeometryOptions:
    """COLMAP's geometric verification, its RANSAC seeded: each pair's result is independent of the thread
    that verifies it."""
    from ..reproducible import SEED

    opts = pycolmap.TwoViewGeometryOptions()
    opts.ransac.random_seed = SEED
    return opts
