"""Snakemake entry point of rule sfm_extend (see refpose.sfm.extend)."""

import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from pathlib import Path

from refpose import io
from refpose.sfm.extend import extend
from refpose.smk import rule_log

with rule_log(snakemake):
    inp = snakemake.input
    # the known cameras: the images' own lines of db_intrinsics.txt as params (a dataset on disk), or the file
    if "db_intrinsics" in inp.keys():
        cameras = io.read_cameras(inp.db_intrinsics)
    else:
        cameras = io.cameras_from_records(snakemake.params.cameras, "db_intrinsics.txt")
    opt = {k: Path(inp[k]) for k in ("extra", "sequences") if k in inp.keys()}
    report = extend(
        Path(snakemake.params.images),
        Path(inp.base),
        Path(inp.base_db),
        Path(snakemake.output.model),
        Path(snakemake.output.database).parent,
        snakemake.params.conf,
        **opt,
        cameras=cameras,
        threads=snakemake.threads,
    )
    io.write_json(snakemake.output.report, report)
