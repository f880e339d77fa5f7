"""Snakemake entry point of rule scene_difficulty: SIFT day/night inliers per pair."""
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # noqa: F821  refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.difficulty import pair_difficulty
from refpose.smk import rule_log

with rule_log(snakemake):  # noqa: F821
    root = Path(snakemake.input.images).parent  # noqa: F821
    pairs = io.read_pairs(root / "day_night_pairs.txt") if (root / "day_night_pairs.txt").exists() else []
    res = pair_difficulty(root / "images", pairs, threads=snakemake.threads)  # noqa: F821
    io.write_json(snakemake.output[0], res)  # noqa: F821
