"""Snakemake entry point of rules dcre_points and twin_dcre_points when queries run in batches
(refine.group_size > 1): the query's DCRE points copied from its batch's folder (rule dcre_batch)."""

import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.smk import rule_log

with rule_log(snakemake):
    query = snakemake.wildcards.query
    logging.getLogger("refpose.evaluate").info(
        f"{query}: rendered in {snakemake.input.batch} (rule dcre_batch; its log under logs/)"
    )
    io.copy_file(Path(snakemake.input.batch) / f"{query}.parquet", snakemake.output[0])
