"""Snakemake entry point of the rules that copy one query's file out of its batch's folder when queries
run in batches (refine.group_size > 1): dcre_points and twin_dcre_points (rule dcre_batch's tables),
baseline_query (rule baseline_batch's records) and baseline_figure (rule baseline_figure_batch's sheets);
params.name is the file in the folder."""

import logging
import sys
from pathlib import Path

sys.path.insert(0, str(Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.smk import rule_log

with rule_log(snakemake):
    src = Path(snakemake.input.batch) / snakemake.params.name
    logging.getLogger("refpose").info(f"{snakemake.wildcards.query}: from {src} (its batch job's log under logs/)")
    io.copy_file(src, snakemake.output[0])
