"""Image retrieval for matching large image sets: a vocabulary tree built from the images' own SIFT
descriptors (pycolmap.VisualIndex) and COLMAP's vocabulary-tree pair generator. No pre-trained tree is
downloaded: it is trained on a random sample of the descriptors in the database."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pycolmap

log = logging.getLogger(__name__)


def build_tree(database: Path, out: Path, names: list[str], num_threads: int = 2, max_train: int = 200_000, seed: int = 0) -> int:
    """Train a vocabulary on the descriptors of ``names`` and write it to ``out``; return the number of
    visual words (about one per 50 training descriptors, 256 to 65536)."""
    db = pycolmap.Database.open(str(database))
    try:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        descs = [db.read_descriptors(ids[n]).data for n in names if n in ids]
    finally:
        db.close()
    allf = np.concatenate([d for d in descs if len(d)]) if descs else np.zeros((0, 128), np.uint8)
    if len(allf) < 1000:
        raise ValueError(f"only {len(allf)} descriptors to train a vocabulary tree")
    rng = np.random.default_rng(seed)
    train = allf[rng.choice(len(allf), min(len(allf), max_train), replace=False)].astype(np.float32)
    words = int(np.clip(2 ** round(np.log2(len(train) / 50)), 256, 65536))
    index = pycolmap.VisualIndex.create(128, 64)
    bo = pycolmap.VisualIndex.BuildOptions()
    bo.num_visual_words, bo.num_threads, bo.num_iterations, bo.num_rounds = words, num_threads, 15, 1
    index.build(bo, pycolmap.FeatureDescriptorsFloat(pycolmap.FeatureExtractorType.SIFT, train))
    out.parent.mkdir(parents=True, exist_ok=True)
    index.write(str(out))
    return words


def pairs(
    database: Path, tree: Path, queries: list[str], names: list[str], k: int = 30, num_threads: int = 2
) -> list[tuple[str, str]]:
    """The ``k`` most similar images of every query (any image of the database), as name pairs."""
    words = build_tree(database, tree, names, num_threads)
    log.info(f"vocabulary tree: {words} visual words from {len(names)} images")
    db = pycolmap.Database.open(str(database))
    try:
        by_id = {im.image_id: im.name for im in db.read_all_images()}
        ids = {n: i for i, n in by_id.items()}
        opts = pycolmap.VocabTreePairingOptions()
        opts.vocab_tree_path, opts.num_images, opts.num_threads = str(tree), k, num_threads
        gen = pycolmap.VocabTreePairGenerator(opts, db, [ids[q] for q in queries if q in ids])
        found = gen.all_pairs()
    finally:
        db.close()
    out = {tuple(sorted((by_id[a], by_id[b]))) for a, b in found if a != b}
    return sorted(out)
