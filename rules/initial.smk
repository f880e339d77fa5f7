# Initial poses of the night queries: given ones, or those of the day photos taken beside them.

# A checkpoint: the refinement's per-query jobs are known once the query list and initial poses are.
checkpoint initial_poses:
    input:
        unpack(lambda w: dataset_files(w.ds, 'queries', 'pairs', 'initial')),
        extended="results/{ds}/sfm/extended",
    output:
        poses="results/{ds}/initial_poses.txt",
        report="results/{ds}/initial_report.json",
    params:
        prefer=lambda w: config["initial"]["prefer"],
    log:
        "logs/{ds}/initial_poses.log",
    threads: 1
    conda:
        "../envs/refpose.yaml"
    script:
        "../scripts/initial_poses.py"
