"""Snakemake entry point of rule gt_sfm (see refpose.gt.sfm)."""
import sys

sys.path.insert(0, str(__import__('pathlib').Path(snakemake.scriptdir).parent))  # noqa: F821  refpose without installing it (conda envs)

from pathlib import Path

import pycolmap

from refpose import io
from refpose.dataset import load_dataset
from refpose.gt.sfm import evaluate
from refpose.smk import rule_log

with rule_log(snakemake):  # noqa: F821
    ds = load_dataset(Path(snakemake.input.images).parent, check_images=False)  # noqa: F821
    rep = evaluate(ds, pycolmap.Reconstruction(snakemake.input.extended), io.read_poses(snakemake.input.initial))  # noqa: F821
    for k, v in rep.items():
        if not isinstance(v, dict):
            print(f"[gt] {k}: {v}")
    io.write_json(snakemake.output[0], rep)  # noqa: F821
