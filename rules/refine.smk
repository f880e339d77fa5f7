# Per-query iterative refinement by view synthesis (refpose.refine): one job per night query, then
# the collected refined poses. Each job gets its query's camera and initial pose as params, so adding a
# query to the lists runs only that query's job.


rule refine_query:
    input:
        mesh="results/{ds}/mesh/mesh.ply",
    output:
        json="results/{ds}/refine/{query}.json",
        inliers="results/{ds}/refine/{query}_inliers.parquet",
        figure=report(
            "results/{ds}/figures/{query}.jpg",
            caption="../report/refine.rst",
            category=REFINE_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "query": "{query}"},
        ),
    params:
        query=lambda w: from_wildcard(w.query),
        image=lambda w: f"{dataset_dir(w.ds)}/images/{from_wildcard(w.query)}",
        spec=query_spec,
        refine=lambda w: config["refine"],
    log:
        "logs/{ds}/refine/{query}.log",
    benchmark:
        "benchmarks/{ds}/refine/{query}.tsv"
    threads: lambda w: config["refine"]["num_threads"]
    wildcard_constraints:
        query="[^/]+",
    conda:
        "../envs/refpose.yaml"
    script:
        "../scripts/refine_query.py"


rule refined_poses:
    input:
        results=lambda w: refine_outputs(w.ds),
        initial="results/{ds}/initial_poses.txt",  # re-evaluates the query list when the checkpoint re-runs
    output:
        poses="results/{ds}/refined_poses.txt",
        summary="results/{ds}/refine_summary.json",
    log:
        "logs/{ds}/refined_poses.log",
    threads: 1
    conda:
        "../envs/refpose.yaml"
    script:
        "../scripts/refined_poses.py"
