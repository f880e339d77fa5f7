"""Snakemake entry point of rule refine_query when queries are refined in batches (refine.group_size > 1):
the query's outputs copied from its batch's folder (rule refine_batch) to where every later rule reads them."""

import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.refine import batch_file_names
from refpose.smk import rule_log

with rule_log(snakemake):
    out = snakemake.output
    record, inliers, figure = (Path(snakemake.input.batch) / n for n in batch_file_names(snakemake.wildcards.query))
    logging.getLogger("refpose.refine").info(
        f"{snakemake.wildcards.query}: refined in {snakemake.input.batch} (rule refine_batch; its log under logs/)"
    )
    for src, dst in ((inliers, out.inliers), (figure, out.figure), (record, out.json)):  # the record last
        io.copy_file(src, dst)
