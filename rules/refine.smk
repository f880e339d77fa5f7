# Per-query iterative refinement by view synthesis (refpose.refine): one job per night query, then the
# collected refined poses. Each job reads the mesh, its query's initial-pose record (camera and pose) and
# its image: adding a query runs only that query's jobs (with batches, its batch's).
#
# refine.group_size > 1 (refpose.scale): a job of rule refine_batch refines that many queries with one
# renderer and one set of networks (the mesh and the weights loaded once) into its folder
# results/<ds>/refine_batches/<batch>/; rule refine_query then copies each query's outputs from there to
# the same files as with one job per query, so every later rule stays as it is.


if SCALE.group_size > 1:

    rule refine_batch:
        input:
            unpack(batch_inputs),
            unpack(refine_mesh),
            unpack(invsfm_inputs),
        output:
            batch=directory("results/{ds}/refine_batches/{batch}"),
        log:
            "logs/{ds}/refine_batches/{batch}.log",
        benchmark:
            "benchmarks/{ds}/refine_batches/{batch}.tsv"
        wildcard_constraints:
            batch="b[0-9]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        resources:
            mem_mb=mem_mb("refine_query"),
            runtime=batch_runtime(),
        params:
            queries=batch_queries,
            images=batch_images,
            refine=lambda w: refine_settings(),
            tiles=tile_settings(),
            invsfm=lambda w: invsfm_settings(),
        script:
            "../scripts/refine_batch.py"

    rule refine_query:
        input:
            batch=query_batch,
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
            # not benchmarks/{ds}/refine/: those measure refinements (refpose.resources)
            "benchmarks/{ds}/refine_copy/{query}.tsv"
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

    rule refine_query:
        input:
            unpack(query_image),
            unpack(refine_mesh),
            unpack(invsfm_inputs),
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
            refine=lambda w: refine_settings(),
            tiles=tile_settings(),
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
