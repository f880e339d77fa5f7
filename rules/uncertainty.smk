# The uncertainty of every refined pose (refpose.uncertainty): sampling, first-order, Monte Carlo, the
# change of the last iteration and the difference to a refinement with other features (refine_compare),
# one job per query from its final inliers, then the table.


if SCALE.group_size > 1:

    # refine_batch's batch refined once more, with uncertainty.compare_features (no fallback); rule
    # refine_compare copies each query's outputs out (refine.group_size, docs/scaling.md)
    use rule refine_batch as compare_batch with:
        output:
            batch=directory("results/{ds}/compare/refine_batches/{batch}"),
        log:
            "logs/{ds}/compare_batches/{batch}.log",
        benchmark:
            "benchmarks/{ds}/compare_batches/{batch}.tsv"
        resources:
            mem_mb=mem_mb("refine_compare"),
            runtime=batch_runtime("refine_compare"),
        params:
            refine=lambda w: compare_refine_settings(),

    rule refine_compare:
        input:
            batch=compare_query_batch,
        output:
            json="results/{ds}/compare/refine/{query}.json",
            inliers="results/{ds}/compare/refine/{query}_inliers.parquet",
            figure="results/{ds}/compare/figures/{query}.jpg",
        log:
            "logs/{ds}/compare/{query}.log",
        benchmark:
            "benchmarks/{ds}/compare_copy/{query}.tsv"
        wildcard_constraints:
            query="[^/]+",
        localrule: True
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        script:
            "../scripts/refine_unbatch.py"

else:

    rule refine_compare:
        """The query refined once more, with uncertainty.compare_features (no fallback): the same job as
        refine_query, its settings aside."""
        input:
            unpack(query_image),
            unpack(refine_mesh),
            unpack(invsfm_inputs),
            initial="results/{ds}/initial/{query}.json",
        output:
            json="results/{ds}/compare/refine/{query}.json",
            inliers="results/{ds}/compare/refine/{query}_inliers.parquet",
            figure="results/{ds}/compare/figures/{query}.jpg",
        log:
            "logs/{ds}/compare/{query}.log",
        benchmark:
            "benchmarks/{ds}/compare/{query}.tsv"
        wildcard_constraints:
            query="[^/]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        resources:
            mem_mb=mem_mb("refine_compare"),
            runtime=runtime("refine_compare"),
        params:
            image=lambda w: f"{image_root(w.ds)}/{from_wildcard(w.query)}",
            refine=lambda w: compare_refine_settings(),
            tiles=tile_settings(),
            invsfm=lambda w: invsfm_settings(),
        script:
            "../scripts/refine_query.py"


rule compare_poses:
    input:
        results=lambda w: per_query(w.ds, "results/{ds}/compare/refine/{query}.json"),
    output:
        poses="results/{ds}/compare/refined_poses.txt",
        summary="results/{ds}/compare/refine_summary.json",
    log:
        "logs/{ds}/compare_poses.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/refined_poses.py"


rule uncertainty_query:
    input:
        unpack(compare_record),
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
    resources:
        mem_mb=mem_mb("uncertainty_query"),
        runtime=runtime("uncertainty_query"),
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
