"""Snakemake entry point of rule check_dataset: parse and cross-check every input file."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.dataset import BASE_MODEL, LIST_FILES, read_dataset
from refpose.smk import rule_log

log = logging.getLogger("refpose.dataset")

with rule_log(snakemake):
    inp = snakemake.input
    files = {k: inp[k] for k in (*LIST_FILES, BASE_MODEL) if k in inp.keys()}
    ds = read_dataset(snakemake.params.images, files)
    s = ds.summary()
    for k, v in s.items():
        log.info(f"{k}: {v if not isinstance(v, list) else len(v)}")
    if s["queries_without_initialisation"]:
        log.warning(
            f"{len(s['queries_without_initialisation'])} queries have neither an initial pose nor a day photo; they will be skipped"
        )
    io.write_json(snakemake.output[0], s)
