"""Snakemake entry point of rule scene_difficulty: SIFT day/night inliers per pair."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.difficulty import pair_difficulty
from refpose.smk import read_input, rule_log

with rule_log(snakemake):
    pairs = read_input(snakemake, "pairs", io.read_pairs, [])
    res = pair_difficulty(Path(snakemake.params.images), pairs, threads=snakemake.threads)
    io.write_json(snakemake.output[0], res)
