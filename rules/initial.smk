# Initial poses of the night queries, one job per query: a given pose, or that of the day photo taken
# beside the query (registered in the extended model, or localized on its own against it). The jobs are
# known when the DAG is built (refpose.plan): a dry run lists them all.


rule localize_day_photo:
    input:
        unpack(lambda w: image_files(w.ds, [from_wildcard(w.image)])),
        model="results/{ds}/sfm/extended",
        database="results/{ds}/sfm/work_extended/database.db",
    output:
        "results/{ds}/localize/{image}.json",
    log:
        "logs/{ds}/localize/{image}.log",
    wildcard_constraints:
        image="[^/]+",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    params:
        # the photo stays a param, so that a missing or broken one fails this photo's job only (with a reason)
        name=lambda w: from_wildcard(w.image),
        images=lambda w: image_root(w.ds),
        camera=day_camera,
        conf=lambda w: config["sfm"],
    script:
        "../scripts/localize_day_photo.py"


rule initial_pose:
    input:
        unpack(initial_inputs),
    output:
        "results/{ds}/initial/{query}.json",
    log:
        "logs/{ds}/initial/{query}.log",
    wildcard_constraints:
        query="[^/]+",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    params:
        name=lambda w: from_wildcard(w.query),
        spec=initial_spec,
        prefer=lambda w: config["initial"]["prefer"],
    script:
        "../scripts/initial_pose.py"


rule initial_poses:
    input:
        records=lambda w: per_query(w.ds, "results/{ds}/initial/{query}.json"),
    output:
        poses="results/{ds}/initial_poses.txt",
        report="results/{ds}/initial_report.json",
    log:
        "logs/{ds}/initial_poses.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    params:
        prefer=lambda w: config["initial"]["prefer"],
    script:
        "../scripts/initial_poses.py"
