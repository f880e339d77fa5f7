"""Snakemake entry point of rule sfm_base (see refpose.sfm.base)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.reproducible import colmap_threads
from refpose.sfm.base import build_base
from refpose.smk import known_cameras, rule_log

with rule_log(snakemake):
    inp = snakemake.input
    opt = {k: Path(inp[k]) for k in ("db", "scale_reference", "base_model") if k in inp.keys()}
    report = build_base(
        Path(snakemake.params.images),
        Path(snakemake.output.model),
        Path(snakemake.output.database).parent,
        snakemake.params.conf,
        db_list=opt.get("db"),
        cameras=known_cameras(snakemake),
        scale_reference=opt.get("scale_reference"),
        base_model=opt.get("base_model"),
        threads=snakemake.threads,  # SIFT extraction: the same features on any number of threads
        mapping_threads=colmap_threads(snakemake.threads, snakemake.params.reproducible),
    )
    io.write_json(snakemake.output.report, report)
