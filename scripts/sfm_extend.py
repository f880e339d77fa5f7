"""Snakemake entry point of rule sfm_extend (see refpose.sfm.extend)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.reproducible import colmap_threads
from refpose.sfm.extend import extend
from refpose.smk import known_cameras, rule_log

with rule_log(snakemake):
    inp = snakemake.input
    opt = {k: Path(inp[k]) for k in ("extra", "sequences") if k in inp.keys()}
    report = extend(
        Path(snakemake.params.images),
        Path(inp.base),
        Path(inp.base_db),
        Path(snakemake.output.model),
        Path(snakemake.output.database).parent,
        snakemake.params.conf,
        **opt,
        cameras=known_cameras(snakemake),
        threads=snakemake.threads,  # SIFT extraction: the same features on any number of threads
        mapping_threads=colmap_threads(snakemake.threads, snakemake.params.reproducible),
        base_given=snakemake.params.base_given,
    )
    io.write_json(snakemake.output.report, report)
