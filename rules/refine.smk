# Per-query iterative refinement by view synthesis (refpose.refine): one job per night query, then the
# collected refined poses. Each job reads the mesh, its query's initial-pose record (camera and pose) and
# its image: adding a query runs only that query's jobs.


rule refine_query:
    input:
        unpack(query_image),
        unpack(invsfm_inputs),
        mesh="results/{ds}/mesh/mesh.ply",
        initial="results/{ds}/initial/{query}.json",
    output:
        json="results/{ds}/refine/{query}.json",
        inliers="results/{ds}/refine/{query}_inliers.parquet",
        figure=report(
            "results/{ds}/figures/{query}.jpg",
            caption="../report/refine.rst",
            category=REFINE_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "query": "{query}"},
        ),
    log:
        "logs/{ds}/refine/{query}.log",
    benchmark:
        "benchmarks/{ds}/refine/{query}.tsv"
    wildcard_constraints:
        query="[^/]+",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    resources:
        mem_mb=mem_mb("refine_query"),
        runtime=runtime("refine_query"),
    params:
        # the image is an input where it exists, and its path a param: a missing or broken image fails
        # this query only (status and reason), and the query re-runs once the image is there
        image=lambda w: f"{image_root(w.ds)}/{from_wildcard(w.query)}",
        refine=lambda w: config["refine"],
        invsfm=lambda w: invsfm_settings(),
    script:
        "../scripts/refine_query.py"


rule refined_poses:
    input:
        results=lambda w: per_query(w.ds, "results/{ds}/refine/{query}.json"),
    output:
        poses="results/{ds}/refined_poses.txt",
        summary="results/{ds}/refine_summary.json",
    log:
        "logs/{ds}/refined_poses.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/refined_poses.py"
