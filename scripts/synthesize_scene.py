"""Snakemake entry point of rule synthesize_scene (see refpose.synthetic.scene)."""

import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose.smk import rule_log
from refpose.synthetic.scene import synthesize

with rule_log(snakemake):
    p = snakemake.params.synthetic
    out = Path(snakemake.output.gt_poses).parents[1]
    # the schema filled in the defaults; refpose.synthetic.scene.synthesize holds them
    synthesize(out, **p, threads=snakemake.threads)
