"""Snakemake entry point of rule initial_poses: the per-query records collected (see refpose.initial)."""

import logging
import sys

sys.path.insert(0, str(__import__("pathlib").Path(snakemake.scriptdir).parent))  # refpose without installing it (conda envs)


from refpose import io
from refpose.initial import collect
from refpose.smk import rule_log

log = logging.getLogger("refpose.initial")

with rule_log(snakemake):
    records = [io.read_json(f) for f in snakemake.input.records]
    poses, report = collect(records, snakemake.params.prefer)
    for q, why in report["skipped"].items():
        log.info(f"skipped {q}: {why}")
    log.info(
        f"{report['with_initial_pose']}/{report['queries']} queries have an initial pose "
        f"({report['from_given']} given, {report['from_day_photo']} from day photos, "
        f"{report['from_localized_day_photo']} of them localized one by one)"
    )
    io.write_poses(
        snakemake.output.poses,
        poses,
        header="initial poses of the night queries (refpose rule initial_poses): name qw qx qy qz tx ty tz (world to camera)\n"
        "sources: results/<ds>/initial_report.json",
    )
    io.write_json(snakemake.output.report, report)
