# Accuracy against ground truth, for datasets that have ground_truth/ (the synthetic town).
# These are the only rules that read ground_truth/ (tests/test_workflow.py checks it).


rule gt_sfm:
    input:
        unpack(lambda w: list_files(w.ds, "db", "extra", "sequences", "queries")),
        unpack(lambda w: ground_truth_extra(w.ds, "images")),
        gt_poses="data/{ds}/ground_truth/poses.txt",
        extended="results/{ds}/sfm/extended",
        initial="results/{ds}/initial_poses.txt",
    output:
        "results/{ds}/gt/sfm.json",
    log:
        "logs/{ds}/gt_sfm.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/gt_sfm.py"


rule gt_mesh:
    input:
        unpack(lambda w: list_files(w.ds, "db", "db_intrinsics")),
        unpack(lambda w: ground_truth_extra(w.ds, "surface_classes")),
        gt_mesh="data/{ds}/ground_truth/mesh.ply",
        gt_poses="data/{ds}/ground_truth/poses.txt",
        mesh="results/{ds}/mesh/mesh.ply",
    output:
        report="results/{ds}/gt/mesh.json",
        figure=report(
            "results/{ds}/figures/mesh_errors.png",
            caption="../report/mesh_errors.rst",
            category="Mesh",
            labels={"dataset": "{ds}", "figure": "where the mesh is wrong or missing"},
        ),
    log:
        "logs/{ds}/gt_mesh.log",
    benchmark:
        "benchmarks/{ds}/gt_mesh.tsv"
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1  # its script takes no thread count; a 2-thread job on 2 cores waited for the run's end
    resources:
        mem_mb=mem_mb("gt_mesh"),
        runtime=runtime("gt_mesh"),
    script:
        "../scripts/gt_mesh.py"


rule gt_refine:
    input:
        unpack(lambda w: list_files(w.ds, "queries")),
        unpack(lambda w: ground_truth_mesh(w.ds)),
        gt_poses="data/{ds}/ground_truth/poses.txt",
        summary="results/{ds}/refine_summary.json",
        poses="results/{ds}/refined_poses.txt",
        mesh="results/{ds}/mesh/mesh.ply",
    output:
        "results/{ds}/gt/refine.json",
    log:
        "logs/{ds}/gt_refine.log",
    benchmark:
        "benchmarks/{ds}/gt_refine.tsv"
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    resources:
        mem_mb=mem_mb("gt_refine"),
        runtime=runtime("gt_refine"),
    script:
        "../scripts/gt_refine.py"


rule gt_floor:
    # the loop's noise floor: every query refined once more from its true pose (refpose.gt.floor)
    input:
        unpack(lambda w: image_files(w.ds, [from_wildcard(q) for q in query_wildcards(w.ds)])),
        unpack(refine_mesh),
        unpack(invsfm_inputs),
        initial=lambda w: per_query(w.ds, "results/{ds}/initial/{query}.json"),
        gt_poses="data/{ds}/ground_truth/poses.txt",
        gt_refine="results/{ds}/gt/refine.json",
    output:
        report="results/{ds}/gt/floor.json",
        figure=report(
            "results/{ds}/figures/floor.png",
            caption="../report/floor.rst",
            category=REFINE_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "figure": "the loop's noise floor"},
        ),
    log:
        "logs/{ds}/gt_floor.log",
    benchmark:
        "benchmarks/{ds}/gt_floor.tsv"
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1  # as a refinement job: one thread per query
    resources:
        mem_mb=mem_mb("refine_query"),
        runtime=all_queries_runtime(),
    params:
        images=lambda w: [f"{image_root(w.ds)}/{from_wildcard(q)}" for q in query_wildcards(w.ds)],
        refine=lambda w: refine_settings(),
        tiles=tile_settings(),
        invsfm=lambda w: invsfm_settings(),
    script:
        "../scripts/gt_floor.py"


rule gt_baselines:
    input:
        gt_poses="data/{ds}/ground_truth/poses.txt",
        refine_summary="results/{ds}/refine_summary.json",
        sift="results/{ds}/baselines/sift_summary.json",
        learned="results/{ds}/baselines/learned_summary.json",
    output:
        "results/{ds}/gt/baselines.json",
    log:
        "logs/{ds}/gt_baselines.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/gt_baselines.py"


rule gt_uncertainty:
    input:
        gt_poses="data/{ds}/ground_truth/poses.txt",
        refine_summary="results/{ds}/refine_summary.json",
        table="results/{ds}/uncertainty.parquet",
    output:
        report="results/{ds}/gt/uncertainty.json",
        figure=report(
            "results/{ds}/figures/uncertainty_calibration.png",
            caption="../report/uncertainty_calibration.rst",
            category="Uncertainty",
            labels={"dataset": "{ds}", "figure": "calibration against the truth"},
        ),
    log:
        "logs/{ds}/gt_uncertainty.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/gt_uncertainty.py"
