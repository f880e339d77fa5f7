# Scoring localization results (refpose.evaluate; docs/evaluate.md): the DCRE points of each reference
# pose (one job per query, or one per batch of refine.group_size queries: rule dcre_batch), the
# submissions of config `evaluate.submissions` against the refined poses, and on a dataset with ground
# truth the paper's Table 1 on the twin.


if SCALE.group_size > 1:

    rule dcre_batch:
        """The DCRE points of a batch's queries (refine.group_size) at one reference: the refined poses, the
        initial ones or the truth (ref), the mesh loaded once; dcre_points and twin_dcre_points copy out."""
        input:
            unpack(dcre_batch_inputs),
            mesh="results/{ds}/mesh/mesh.ply",
        output:
            batch=directory("results/{ds}/evaluation/dcre_batches/{ref}/{batch}"),
        log:
            "logs/{ds}/evaluation/dcre_batches/{ref}/{batch}.log",
        benchmark:
            "benchmarks/{ds}/evaluation/dcre_batches/{ref}/{batch}.tsv"
        wildcard_constraints:
            ref="refined|initial|truth",
            batch="b[0-9]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            queries=batch_queries,
            stride=lambda w: evaluate_conf()["dcre_stride"],
            renderer=lambda w: evaluate_conf()["renderer"],
        script:
            "../scripts/dcre_points.py"

    rule dcre_points:
        input:
            batch=lambda w: batch_of(w, "evaluation/dcre_batches/refined"),
        output:
            "results/{ds}/evaluation/dcre/{query}.parquet",
        log:
            "logs/{ds}/evaluation/dcre/{query}.log",
        wildcard_constraints:
            query="[^/]+",
        localrule: True
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            name=lambda w: f"{w.query}.parquet",
        script:
            "../scripts/batch_copy.py"

    rule twin_dcre_points:
        input:
            batch=lambda w: batch_of(w, f"evaluation/dcre_batches/{w.ref}"),
        output:
            "results/{ds}/evaluation/twin/dcre_{ref}/{query}.parquet",
        log:
            "logs/{ds}/evaluation/twin/dcre_{ref}/{query}.log",
        wildcard_constraints:
            query="[^/]+",
            ref="initial|truth",
        localrule: True
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            name=lambda w: f"{w.query}.parquet",
        script:
            "../scripts/batch_copy.py"

else:

    rule dcre_points:
        input:
            pose="results/{ds}/refine/{query}.json",
            initial="results/{ds}/initial/{query}.json",
            mesh="results/{ds}/mesh/mesh.ply",
        output:
            "results/{ds}/evaluation/dcre/{query}.parquet",
        log:
            "logs/{ds}/evaluation/dcre/{query}.log",
        benchmark:
            "benchmarks/{ds}/evaluation/dcre/{query}.tsv"
        wildcard_constraints:
            query="[^/]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            stride=lambda w: evaluate_conf()["dcre_stride"],
            renderer=lambda w: evaluate_conf()["renderer"],
        script:
            "../scripts/dcre_points.py"

    rule twin_dcre_points:
        input:
            unpack(twin_pose_input),
            initial="results/{ds}/initial/{query}.json",
            mesh="results/{ds}/mesh/mesh.ply",
        output:
            "results/{ds}/evaluation/twin/dcre_{ref}/{query}.parquet",
        log:
            "logs/{ds}/evaluation/twin/dcre_{ref}/{query}.log",
        benchmark:
            "benchmarks/{ds}/evaluation/twin/dcre_{ref}/{query}.tsv"
        wildcard_constraints:
            query="[^/]+",
            ref="initial|truth",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            stride=lambda w: evaluate_conf()["dcre_stride"],
            renderer=lambda w: evaluate_conf()["renderer"],
        script:
            "../scripts/dcre_points.py"


rule evaluate:
    input:
        submissions=lambda w: list(submissions().values()),
        poses="results/{ds}/refined_poses.txt",
        summary="results/{ds}/refine_summary.json",
        uncertainty="results/{ds}/uncertainty.parquet",
        initial=lambda w: per_query(w.ds, "results/{ds}/initial/{query}.json"),
        inliers=lambda w: per_query(w.ds, "results/{ds}/refine/{query}_inliers.parquet"),
        dcre=lambda w: per_query(w.ds, "results/{ds}/evaluation/dcre/{query}.parquet"),
    output:
        per_query="results/{ds}/evaluation/submissions/per_query.parquet",
        csv="results/{ds}/evaluation/submissions/per_query.csv",
        summary="results/{ds}/evaluation/submissions/summary.json",
        table="results/{ds}/evaluation/submissions/table.md",
        figure=report(
            "results/{ds}/figures/evaluation/submissions_cumulative.png",
            caption="../report/evaluation_cumulative.rst",
            category=EVALUATION_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "figure": "submissions vs refined poses"},
        ),
    log:
        "logs/{ds}/evaluate.log",
    benchmark:
        "benchmarks/{ds}/evaluate.tsv"
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    params:
        labels=lambda w: list(submissions()),
    script:
        "../scripts/evaluate_submissions.py"


rule table1_twin:
    input:
        rows=lambda w: list(twin_rows(w.ds).values()),
        gt_poses="data/{ds}/ground_truth/poses.txt",
        initial_poses="results/{ds}/initial_poses.txt",
        refined="results/{ds}/refined_poses.txt",
        summary="results/{ds}/refine_summary.json",
        uncertainty="results/{ds}/uncertainty.parquet",
        initial=lambda w: per_query(w.ds, "results/{ds}/initial/{query}.json"),
        inliers=lambda w: per_query(w.ds, "results/{ds}/refine/{query}_inliers.parquet"),
        dcre=lambda w: per_query(w.ds, "results/{ds}/evaluation/dcre/{query}.parquet"),
        dcre_initial=lambda w: per_query(w.ds, "results/{ds}/evaluation/twin/dcre_initial/{query}.parquet"),
        dcre_truth=lambda w: per_query(w.ds, "results/{ds}/evaluation/twin/dcre_truth/{query}.parquet"),
    output:
        table="results/{ds}/evaluation/table1.md",
        report="results/{ds}/evaluation/table1.json",
        per_query="results/{ds}/evaluation/table1_per_query.parquet",
        figure=report(
            "results/{ds}/figures/evaluation/table1_gap.png",
            caption="../report/evaluation_table1_gap.rst",
            category=EVALUATION_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "figure": "Table-1 twin: gap to the truth"},
        ),
        cumulative_initial=report(
            "results/{ds}/figures/evaluation/table1_cumulative_initial.png",
            caption="../report/evaluation_cumulative.rst",
            category=EVALUATION_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "figure": "Table-1 twin vs initial poses"},
        ),
        cumulative_refined=report(
            "results/{ds}/figures/evaluation/table1_cumulative_refined.png",
            caption="../report/evaluation_cumulative.rst",
            category=EVALUATION_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "figure": "Table-1 twin vs refined poses"},
        ),
        cumulative_truth=report(
            "results/{ds}/figures/evaluation/table1_cumulative_truth.png",
            caption="../report/evaluation_cumulative.rst",
            category=EVALUATION_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "figure": "Table-1 twin vs truth"},
        ),
    log:
        "logs/{ds}/table1_twin.log",
    benchmark:
        "benchmarks/{ds}/table1_twin.tsv"
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    params:
        rows=lambda w: list(twin_rows(w.ds)),
        conf=lambda w: {k: evaluate_conf()[k] for k in ("twin_noise_m", "twin_noise_deg", "seed")},
    script:
        "../scripts/table1_twin.py"
