# Sensitivity of the refinement to the initial pose (refpose.sensitivity, the paper's Fig. 14): a grid of
# rotation × position errors around the reference pose, one job per query and cell. Its own target,
# `snakemake --cores 2 sensitivity`, not in the default one.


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
        conf=lambda w: config["sensitivity"],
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
        conf=lambda w: config["sensitivity"],
    script:
        "../scripts/sensitivity_table.py"


# `snakemake --cores 2 sensitivity`: the sensitivity of the default dataset
rule sensitivity:
    input:
        rules.sensitivity_table.output.summary.format(ds=DS),
        rules.sensitivity_table.output.figure.format(ds=DS),
    localrule: True
