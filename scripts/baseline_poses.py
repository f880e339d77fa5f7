"""Snakemake entry point of rule baseline_poses: one baseline's per-query records collected into
<method>_poses.txt (registered queries) and <method>_summary.json."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)

from refpose import io
from refpose.baselines.register import collect
from refpose.smk import rule_log

with rule_log(snakemake):
    log = logging.getLogger("refpose.baselines")
    method = snakemake.wildcards.method
    poses, summary = collect([io.read_json(p) for p in snakemake.input.records])
    log.info(f"{method}: {summary['registered']}/{summary['n_queries']} registered")
    for q, s in summary["queries"].items():
        if s["status"] != "registered":
            log.info(f"  {q}: {s['reason']}")
    io.write_poses(
        snakemake.output.poses,
        poses,
        header=f"{method} registration baseline (refpose rule baseline_poses): name qw qx qy qz tx ty tz (world to camera)\n"
        f"registered queries only; status and reason of each: {method}_summary.json",
    )
    io.write_json(snakemake.output.summary, summary)
