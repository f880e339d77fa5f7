"""Snakemake entry point of rule localize_day_photo: one day photo outside the model, localized against
the fixed extended model (see refpose.sfm.localize)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

import torch

from refpose import io
from refpose.sfm.localize import LocalizeConf, localize
from refpose.smk import rule_log

log = logging.getLogger("refpose.localize")

with rule_log(snakemake):
    p = snakemake.params
    camera = io.camera_from_record(p.camera) if p.camera else None
    torch.set_num_threads(snakemake.threads)  # the matcher runs on torch
    rec = localize(
        Path(snakemake.input.model),
        Path(snakemake.input.database),
        Path(p.images),
        p.name,
        camera,
        LocalizeConf.from_sfm(p.conf, snakemake.threads),
        threads=snakemake.threads,
    )
    log.info(f"{p.name}: {rec['status']}: {rec['reason']}")
    io.write_json(snakemake.output[0], rec)
