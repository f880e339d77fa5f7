"""Snakemake entry point of rule gt_uncertainty (see refpose.gt.uncertainty)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

import pandas as pd

from refpose import io
from refpose.figures import calibration_plot
from refpose.gt.uncertainty import evaluate
from refpose.smk import rule_log

with rule_log(snakemake):
    inp, out = snakemake.input, snakemake.output
    rep, points = evaluate(pd.read_parquet(inp.table), io.read_json(inp.refine_summary), io.read_poses(inp.gt_poses))
    log = logging.getLogger("refpose.gt")
    for name, r in rep["estimates"].items():
        log.info(f"{name}: bounds both at 1x/2x/3x {r['bounds_both_1x']:.2f}/{r['bounds_both_2x']:.2f}/{r['bounds_both_3x']:.2f}")
    log.info(f"reported: {rep['reported']}")
    shown = {k: v for k, v in points.items() if k.endswith("/median")}  # one statistic (the paper's): the plot stays readable
    best = rep["reported"]
    title = f"{snakemake.wildcards.ds}: true error against the median of each uncertainty estimate"
    if best:
        title += f"; bounds >= 90 %: {best['estimate']} x {best['multiple']}"
    with io.atomic_path(out.figure) as tmp:
        calibration_plot(shown, tmp, title)
    io.write_json(out.report, rep)
