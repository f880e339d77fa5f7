# Structure from motion with pycolmap: the base model (given or built), scaled to metres.


rule sfm_base:
    input:
        unpack(lambda w: dataset_files(w.ds, 'db', 'db_intrinsics', 'scale_reference', 'base_model')),
    output:
        model=directory("results/{ds}/sfm/base"),
        report="results/{ds}/sfm/base_report.json",
    params:
        work=lambda w: f"results/{w.ds}/sfm/work_base",
        conf=lambda w: config.get("sfm", {}),
    log:
        "logs/{ds}/sfm_base.log",
    benchmark:
        "benchmarks/{ds}/sfm_base.tsv"
    threads: 2
    conda:
        "../envs/refpose.yaml"
    script:
        "../scripts/sfm_base.py"


rule sfm_extend:
    input:
        unpack(lambda w: dataset_files(w.ds, 'db', 'extra', 'sequences')),
        base="results/{ds}/sfm/base",
        base_report="results/{ds}/sfm/base_report.json",
    output:
        model=directory("results/{ds}/sfm/extended"),
        report="results/{ds}/sfm/extended_report.json",
    params:
        base_db=lambda w: f"results/{w.ds}/sfm/work_base/database.db",
        work=lambda w: f"results/{w.ds}/sfm/work_extended",
        conf=lambda w: config.get("sfm", {}),
    log:
        "logs/{ds}/sfm_extend.log",
    benchmark:
        "benchmarks/{ds}/sfm_extend.tsv"
    threads: 2
    conda:
        "../envs/refpose.yaml"
    script:
        "../scripts/sfm_extend.py"


rule sfm_reference:
    input:
        unpack(lambda w: dataset_files(w.ds, 'db')),
        base="results/{ds}/sfm/base",
        extended="results/{ds}/sfm/extended",
    output:
        model=directory("results/{ds}/sfm/reference"),
        stats="results/{ds}/sfm/stats.json",
    log:
        "logs/{ds}/sfm_reference.log",
    threads: 1
    conda:
        "../envs/refpose.yaml"
    script:
        "../scripts/sfm_reference.py"
