# Sensitivity of the refinement to the initial pose (refpose.sensitivity, the paper's Fig. 14): a grid of
# rotation × position errors around the reference pose, one job per query and cell (with
# sensitivity.cells_per_job > 1, rule sensitivity_batch runs that many cells of a query in one job and
# sensitivity_cell copies each cell's record out). Its own target,
# `snakemake --cores 2 sensitivity`, not in the default one.


if sensitivity_conf().cells_per_job > 1:

    rule sensitivity_batch:
        """``sensitivity.cells_per_job`` cells of one query in one job: the mesh, the networks and the
        query's features loaded once; one record per cell in the batch's folder."""
        input:
            unpack(query_image),
            unpack(sensitivity_reference),
            unpack(invsfm_inputs),
            unpack(render_mesh),
            initial="results/{ds}/initial/{query}.json",
        output:
            batch=directory("results/{ds}/sensitivity_batches/{query}/{batch}"),
        log:
            "logs/{ds}/sensitivity_batches/{query}/{batch}.log",
        benchmark:
            "benchmarks/{ds}/sensitivity_batches/{query}/{batch}.tsv"
        wildcard_constraints:
            query="[^/]+",
            batch="b[0-9]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        resources:
            mem_mb=mem_mb("sensitivity_cell"),
            runtime=lambda w, attempt: runtime("sensitivity_cell")(w, attempt) * len(sensitivity_batch_cells(w)),
        params:
            image=lambda w: f"{image_root(w.ds)}/{from_wildcard(w.query)}",
            cells=sensitivity_batch_cells,
            conf=lambda w: sensitivity_settings(),
            refine=lambda w: refine_settings(),
            invsfm=lambda w: invsfm_settings(),
        script:
            "../scripts/sensitivity_batch.py"

    rule sensitivity_cell:
        input:
            batch=sensitivity_cell_batch,
        output:
            "results/{ds}/sensitivity/{query}/{cell}.json",
        log:
            "logs/{ds}/sensitivity/{query}/{cell}.log",
        wildcard_constraints:
            query="[^/]+",
            cell="r[0-9.]+_p[0-9.]+",
        localrule: True
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        script:
            "../scripts/sensitivity_unbatch.py"

else:

    rule sensitivity_cell:
        input:
            unpack(query_image),
            unpack(sensitivity_reference),
            unpack(invsfm_inputs),
            unpack(render_mesh),
            initial="results/{ds}/initial/{query}.json",
        output:
            "results/{ds}/sensitivity/{query}/{cell}.json",
        log:
            "logs/{ds}/sensitivity/{query}/{cell}.log",
        benchmark:
            "benchmarks/{ds}/sensitivity/{query}/{cell}.tsv"
        wildcard_constraints:
            query="[^/]+",
            cell="r[0-9.]+_p[0-9.]+",
        shadow:
            SHADOW
        conda:
            "../envs/refpose.yaml"
        threads: 1
        resources:
            mem_mb=mem_mb("sensitivity_cell"),
            runtime=runtime("sensitivity_cell"),
        params:
            image=lambda w: f"{image_root(w.ds)}/{from_wildcard(w.query)}",
            conf=lambda w: sensitivity_settings(),
            refine=lambda w: refine_settings(),
            invsfm=lambda w: invsfm_settings(),
        script:
            "../scripts/sensitivity_cell.py"


rule sensitivity_table:
    input:
        cells=sensitivity_cells,
    output:
        table="results/{ds}/sensitivity.parquet",
        summary="results/{ds}/sensitivity_summary.json",
        figure=report(
            "results/{ds}/figures/sensitivity.png",
            caption="../report/sensitivity.rst",
            category="Uncertainty",
            labels={"dataset": "{ds}", "figure": "sensitivity to the initial pose"},
        ),
    log:
        "logs/{ds}/sensitivity_table.log",
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 1
    params:
        conf=lambda w: sensitivity_settings(),
    script:
        "../scripts/sensitivity_table.py"


# `snakemake --cores 2 sensitivity`: the sensitivity of the default dataset
rule sensitivity:
    input:
        rules.sensitivity_table.output.summary.format(ds=DS),
        rules.sensitivity_table.output.figure.format(ds=DS),
    localrule: True
