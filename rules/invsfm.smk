# invSfM rendering (refpose.invsfm, docs/invsfm.md): a small U-Net trained on the database images renders a
# view from the reference model's points and SIFT descriptors. Its job runs only when refine.views names
# invsfm (rules/common.smk: INVSFM_RULES, invsfm_inputs).


rule invsfm_train:
    input:
        unpack(lambda w: model_images(w.ds, plan(w.ds).db)),
        reference="results/{ds}/sfm/reference",
        database="results/{ds}/sfm/work_extended/database.db",
        mesh="results/{ds}/mesh/mesh.ply",
    output:
        weights="results/{ds}/invsfm/weights.pt",
        record="results/{ds}/invsfm/train.json",
        figure=report(
            "results/{ds}/invsfm/validation.jpg",
            caption="../report/invsfm.rst",
            category=REFINE_FIGURE_CATEGORY,
            labels={"dataset": "{ds}", "figure": "invSfM validation"},
        ),
    log:
        "logs/{ds}/invsfm_train.log",
    benchmark:
        "benchmarks/{ds}/invsfm_train.tsv"
    shadow:
        SHADOW
    conda:
        "../envs/refpose.yaml"
    threads: 2
    resources:
        runtime=lambda w: int(config["invsfm"]["train_minutes"]) + 10,
    params:
        images=lambda w: image_root(w.ds),
        invsfm=lambda w: config["invsfm"],
        renderer=lambda w: config["refine"]["renderer"],
    script:
        "../scripts/invsfm_train.py"
