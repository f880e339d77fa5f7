# Registration baselines (the paper's Sect. 5.3; refpose.baselines): every night query registered directly
# against the model with COLMAP SIFT and with learned features (on the model re-triangulated with them),
# one job per query and method (or per batch of refine.group_size queries: rule baseline_batch), compared
# with the refined poses.


rule baseline_model:
    input:
        unpack(lambda w: list_files(w.ds, "extra")),
        reference="results/{ds}/sfm/reference",
        extended="results/{ds}/sfm/extended",
    output:
        model=directory("results/{ds}/baselines/model"),
        stats="results/{ds}/baselines/model_stats.json",
    log:
        "logs/{ds}/baselines/model.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/baseline_model.py"


rule baseline_learned_model:
    input:
        unpack(lambda w: model_images(w.ds, [*plan(w.ds).db, *plan(w.ds).extra])),
        model="results/{ds}/baselines/model",
    output:
        model=directory("results/{ds}/baselines/learned/model"),
        features="results/{ds}/baselines/learned/features.npz",
        report="results/{ds}/baselines/learned/report.json",
    log:
        "logs/{ds}/baselines/learned_model.log",
    benchmark:
        "benchmarks/{ds}/baselines/learned_model.tsv"
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    # one thread: a 2-thread job on 2 cores waited for the run's end (docs/scaling.md), with its 24 query jobs
    threads: 1
    resources:
        mem_mb=mem_mb("baseline_learned_model"),
        runtime=runtime("baseline_learned_model"),
    params:
        images=lambda w: image_root(w.ds),
        conf=lambda w: baseline_conf("learned_model"),
        reproducible=lambda w: reproducible(w.ds),
        d2net_weights=lambda w: config["refine"]["d2net_weights"],
    script:
        "../scripts/baseline_learned_model.py"


if SCALE.group_size > 1:

    rule baseline_batch:
        """A batch's queries (refine.group_size) registered with one method, the model, the features and
        the networks loaded once; baseline_query copies each record out."""
        input:
            unpack(batch_inputs),
            unpack(baseline_sources),
        output:
            batch=directory("results/{ds}/baselines/batches/{method}/{batch}"),
        log:
            "logs/{ds}/baselines/batches/{method}/{batch}.log",
        benchmark:
            "benchmarks/{ds}/baselines/batches/{method}/{batch}.tsv"
        wildcard_constraints:
            method="sift|learned",
            batch="b[0-9]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        resources:
            mem_mb=mem_mb("baseline_query"),
            runtime=batch_runtime("baseline_query"),
        params:
            queries=batch_queries,
            images=lambda w: image_root(w.ds),
            conf=lambda w: baseline_conf(w.method),
            refine=lambda w: refine_acceptance(),
            sfm=baseline_sfm,  # each method's own settings only: a change of the other's re-runs nothing here
            d2net_weights=baseline_d2net_weights,
        script:
            "../scripts/baseline_query.py"

    rule baseline_query:
        input:
            batch=lambda w: batch_of(w, f"baselines/batches/{w.method}"),
        output:
            "results/{ds}/baselines/{method}/{query}.json",
        log:
            "logs/{ds}/baselines/{method}/{query}.log",
        wildcard_constraints:
            method="sift|learned",
            query="[^/]+",
        localrule: True
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            name=lambda w: f"{w.query}.json",
        script:
            "../scripts/batch_copy.py"

else:

    rule baseline_query:
        input:
            unpack(query_image),
            unpack(baseline_inputs),
        output:
            "results/{ds}/baselines/{method}/{query}.json",
        log:
            "logs/{ds}/baselines/{method}/{query}.log",
        benchmark:
            "benchmarks/{ds}/baselines/{method}/{query}.tsv"
        wildcard_constraints:
            method="sift|learned",
            query="[^/]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        resources:
            mem_mb=mem_mb("baseline_query"),
            runtime=runtime("baseline_query"),
        params:
            # the image is a param as in refine_query: a missing one fails this query only
            images=lambda w: image_root(w.ds),
            conf=lambda w: baseline_conf(w.method),
            refine=lambda w: refine_acceptance(),
            sfm=baseline_sfm,  # each method's own settings only: a change of the other's re-runs nothing here
            d2net_weights=baseline_d2net_weights,
        script:
            "../scripts/baseline_query.py"


rule baseline_poses:
    input:
        records=lambda w: per_query(w.ds, f"results/{{ds}}/baselines/{w.method}/{{query}}.json"),
    output:
        poses="results/{ds}/baselines/{method}_poses.txt",
        summary="results/{ds}/baselines/{method}_summary.json",
    log:
        "logs/{ds}/baselines/{method}_poses.log",
    wildcard_constraints:
        method="sift|learned",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/baseline_poses.py"


rule baseline_differences:
    input:
        refine_summary="results/{ds}/refine_summary.json",
        sift="results/{ds}/baselines/sift_summary.json",
        learned="results/{ds}/baselines/learned_summary.json",
    output:
        table="results/{ds}/baselines/differences.parquet",
        summary="results/{ds}/baselines/differences_summary.json",
        figure=report(
            "results/{ds}/figures/baselines_cumulative.png",
            caption="../report/baselines_cumulative.rst",
            category=BASELINE_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "figure": "cumulative differences"},
        ),
    log:
        "logs/{ds}/baselines/differences.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    script:
        "../scripts/baseline_differences.py"


if SCALE.group_size > 1:

    rule baseline_figure_batch:
        """The review sheets of a batch's queries (refine.group_size) with one renderer and one set of
        networks (the mesh and the weights loaded once); baseline_figure copies each sheet out."""
        input:
            unpack(batch_inputs),
            unpack(render_mesh),
            refined=lambda w: batch_files(w, "results/{ds}/refine/{query}.json"),
            sift=lambda w: batch_files(w, "results/{ds}/baselines/sift/{query}.json"),
            learned=lambda w: batch_files(w, "results/{ds}/baselines/learned/{query}.json"),
        output:
            batch=directory("results/{ds}/baselines/figure_batches/{batch}"),
        log:
            "logs/{ds}/baselines/figure_batches/{batch}.log",
        benchmark:
            "benchmarks/{ds}/baselines/figure_batches/{batch}.tsv"
        wildcard_constraints:
            batch="b[0-9]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            queries=batch_queries,
            image=batch_images,  # as in baseline_figure: a missing image gives its query a sheet saying so
            refine=lambda w: refine_settings(),
        script:
            "../scripts/baseline_figure.py"

    rule baseline_figure:
        input:
            batch=lambda w: batch_of(w, "baselines/figure_batches"),
        output:
            report(
                "results/{ds}/figures/baselines/{query}.jpg",
                caption="../report/baselines_review.rst",
                category=BASELINE_FIGURE_CATEGORY,
                labels={"dataset": "{ds}", "query": "{query}"},
            ),
        log:
            "logs/{ds}/baselines/figure/{query}.log",
        wildcard_constraints:
            query="[^/]+",
        localrule: True
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            name=lambda w: f"{w.query}.jpg",
        script:
            "../scripts/batch_copy.py"

else:

    rule baseline_figure:
        input:
            unpack(query_image),
            unpack(render_mesh),
            initial="results/{ds}/initial/{query}.json",
            refined="results/{ds}/refine/{query}.json",
            sift="results/{ds}/baselines/sift/{query}.json",
            learned="results/{ds}/baselines/learned/{query}.json",
        output:
            report(
                "results/{ds}/figures/baselines/{query}.jpg",
                caption="../report/baselines_review.rst",
                category=BASELINE_FIGURE_CATEGORY,
                labels={"dataset": "{ds}", "query": "{query}"},
            ),
        log:
            "logs/{ds}/baselines/figure/{query}.log",
        wildcard_constraints:
            query="[^/]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        params:
            image=lambda w: f"{image_root(w.ds)}/{from_wildcard(w.query)}",
            refine=lambda w: refine_settings(),
        script:
            "../scripts/baseline_figure.py"


# results/{ds}/baselines/learned/report.json is the learned model's report, not a query's record
ruleorder: baseline_learned_model > baseline_query
