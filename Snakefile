# refpose: reference poses for long-term visual localization benchmarks.
#   snakemake --cores 2                                   # the default dataset (config.yaml: dataset)
#   snakemake --cores 2 --config dataset=synthtown_tiny   # another one
#   snakemake -n --cores 2                                # what would run, and why
from snakemake.utils import min_version

min_version("9.0")


configfile: "config.yaml"


include: "rules/common.smk"
include: "rules/synthetic.smk"
include: "rules/dataset.smk"
include: "rules/sfm.smk"
include: "rules/initial.smk"
include: "rules/mvs.smk"
include: "rules/invsfm.smk"
include: "rules/refine.smk"
include: "rules/baselines.smk"
include: "rules/uncertainty.smk"
include: "rules/sensitivity.smk"
include: "rules/evaluate.smk"
include: "rules/package.smk"
include: "rules/gt.smk"


rule all:
    default_target: True
    input:
        all_targets(DS),
