"""Matching image pairs with COLMAP's SIFT matcher and geometric verification."""

from __future__ import annotations

from pathlib import Path

import pycolmap


def match_exhaustive(database: Path, num_threads: int = 2) -> None:
    opts = pycolmap.FeatureMatchingOptions()
    opts.num_threads = num_threads
    pycolmap.match_exhaustive(database, matching_options=opts, device=pycolmap.Device.cpu)


def match_pairs(database: Path, pairs: list[tuple[str, str]], pairs_file: Path, num_threads: int = 2) -> None:
    """Match the given image pairs (names), e.g. from retrieval or covisibility."""
    pairs_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
    opts = pycolmap.FeatureMatchingOptions()
    opts.num_threads = num_threads
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = str(pairs_file)
    pycolmap.match_image_pairs(database, matching_options=opts, pairing_options=pairing, device=pycolmap.Device.cpu)
