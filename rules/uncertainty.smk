# The uncertainty of every refined pose (refpose.uncertainty): sampling, first-order, Monte Carlo and the
# change of the last iteration, one job per query from its final inliers, then the table.


rule uncertainty_query:
    input:
        refined="results/{ds}/refine/{query}.json",
        inliers="results/{ds}/refine/{query}_inliers.parquet",
        initial="results/{ds}/initial/{query}.json",
    output:
        "results/{ds}/uncertainty/{query}.json",
    log:
        "logs/{ds}/uncertainty/{query}.log",
    benchmark:
        "benchmarks/{ds}/uncertainty/{query}.tsv"
    wildcard_constraints:
        query="[^/]+",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    params:
        conf=lambda w: uncertainty_settings(),
        refine=lambda w: refine_acceptance(),
    script:
        "../scripts/uncertainty_query.py"


rule uncertainty_table:
    input:
        records=lambda w: per_query(w.ds, "results/{ds}/uncertainty/{query}.json"),
    output:
        table="results/{ds}/uncertainty.parquet",
        summary="results/{ds}/uncertainty_summary.json",
    log:
        "logs/{ds}/uncertainty_table.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    params:
        reported=lambda w: config["uncertainty"]["reported"],
        multiple=lambda w: config["uncertainty"]["reported_multiple"],
    script:
        "../scripts/uncertainty_table.py"
