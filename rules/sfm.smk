# Structure from motion with pycolmap: the base model (given or built), scaled to metres, extended with the
# extra day images and sequences, and the published reference model (database images only).


rule sfm_base:
    input:
        unpack(lambda w: list_files(w.ds, "db", "scale_reference")),
        unpack(lambda w: camera_lists(w.ds, plan(w.ds).db)),
        unpack(lambda w: base_model(w.ds)),
        unpack(lambda w: model_images(w.ds, plan(w.ds).db)),
    output:
        model=directory("results/{ds}/sfm/base"),
        report="results/{ds}/sfm/base_report.json",
        database="results/{ds}/sfm/work_base/database.db",
    log:
        "logs/{ds}/sfm_base.log",
    benchmark:
        "benchmarks/{ds}/sfm_base.tsv"
    priority: CHAIN_PRIORITY
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 2
    resources:
        mem_mb=mem_mb("sfm_base"),
        runtime=runtime("sfm_base"),
    params:
        reproducible=lambda w: reproducible(w.ds),
        images=lambda w: image_root(w.ds),
        cameras=lambda w: camera_params(w.ds, plan(w.ds).db),
        conf=lambda w: config["sfm"],
    script:
        "../scripts/sfm_base.py"


rule sfm_extend:
    input:
        unpack(lambda w: list_files(w.ds, "extra", "sequences")),
        unpack(lambda w: camera_lists(w.ds, [*plan(w.ds).extra, *plan(w.ds).sequences])),
        # the new images, and the base model's: the final adjustment (sfm.keypoint_adjustment) reads them all
        unpack(lambda w: model_images(w.ds, [*plan(w.ds).db, *plan(w.ds).extra, *plan(w.ds).sequences])),
        base="results/{ds}/sfm/base",
        base_db="results/{ds}/sfm/work_base/database.db",
    output:
        model=directory("results/{ds}/sfm/extended"),
        report="results/{ds}/sfm/extended_report.json",
        # every model image's SIFT features: the day photos outside the model are localized against them
        database="results/{ds}/sfm/work_extended/database.db",
    log:
        "logs/{ds}/sfm_extend.log",
    benchmark:
        "benchmarks/{ds}/sfm_extend.tsv"
    priority: CHAIN_PRIORITY
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 2
    resources:
        mem_mb=mem_mb("sfm_extend"),
        runtime=runtime("sfm_extend"),
    params:
        reproducible=lambda w: reproducible(w.ds),
        images=lambda w: image_root(w.ds),
        cameras=lambda w: camera_params(w.ds, [*plan(w.ds).extra, *plan(w.ds).sequences]),
        conf=lambda w: config["sfm"],
        # sfm.extend_base_poses auto: a given base_model/ keeps its poses, a model built here is adjusted
        base_given=lambda w: bool(base_model(w.ds)),
    script:
        "../scripts/sfm_extend.py"


rule sfm_reference:
    input:
        unpack(lambda w: list_files(w.ds, "db", "extra", "sequences")),
        base="results/{ds}/sfm/base",
        extended="results/{ds}/sfm/extended",
        # base_poses: whether the extension held the database poses (checked bit for bit) or adjusted them
        extended_report="results/{ds}/sfm/extended_report.json",
    output:
        model=directory("results/{ds}/sfm/reference"),
        stats="results/{ds}/sfm/stats.json",
    log:
        "logs/{ds}/sfm_reference.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/sfm_reference.py"
