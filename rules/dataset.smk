# Checks of a dataset's input layout, and how hard its day/night pairs are for classical features.


rule check_dataset:
    input:
        unpack(lambda w: dataset_files(w.ds)),
    output:
        "results/{ds}/dataset_check.json",
    log:
        "logs/{ds}/check_dataset.log",
    threads: 1
    conda:
        "../envs/refpose.yaml"
    script:
        "../scripts/check_dataset.py"


rule scene_difficulty:
    input:
        unpack(lambda w: dataset_files(w.ds, 'queries', 'pairs')),
        check="results/{ds}/dataset_check.json",
    output:
        report(
            "results/{ds}/scene/difficulty.json",
            caption="../report/difficulty.rst",
            category="Dataset",
            labels={"dataset": "{ds}", "figure": "day-night SIFT inliers"},
        ),
    log:
        "logs/{ds}/scene_difficulty.log",
    benchmark:
        "benchmarks/{ds}/scene_difficulty.tsv"
    threads: 2
    conda:
        "../envs/refpose.yaml"
    script:
        "../scripts/scene_difficulty.py"
