# Snakemake profile: refpose on a SLURM cluster with GPUs (snakemake-executor-plugin-slurm, pinned in requirements.txt).
#   snakemake --profile profiles/slurm-gpu  (after filling in slurm_account and slurm_partition below)
# README.md, "On a SLURM cluster": the shared file system, where the logs go, the SLURM versions tested.
# Each job asks SLURM for its rule's `threads` (--cpus-per-task), `mem_mb` (--mem) and `runtime`
# (minutes, --time): the rules' resources, estimated from measured benchmark files (refpose/resources.py);
# a job that fails is resubmitted once with twice the memory and time (retries, the estimates' `attempt`).
executor: slurm
jobs: 200                      # jobs queued or running at once
retries: 1
latency-wait: 60               # seconds to wait for a job's outputs to appear on the shared file system
rerun-incomplete: true
printshellcmds: true
# the sensitivity grid as one job per query and cell, for the cluster to spread (config.yaml's 25 runs a
# query's grid in one job, as suits one machine). A --config on the command line replaces this list:
# repeat it there.
config:
  - "sensitivity={cells_per_job: 1}"
# rules without a measured estimate (refpose.resources.DEFAULT; tests/test_slurm.py checks they agree)
# and your cluster's account and partition (a --default-resources on the command line replaces this list)
default-resources:
  mem_mb: 1000
  runtime: 15
  # slurm_account: my_account
  # slurm_partition: my_partition
# The plugin's settings (snakemake --help: "slurm executor settings").
# Job states from squeue, not sacct: this works without SLURM's accounting storage (slurmdbd), and the
# plugin falls back to sacct itself where the cluster's MinJobAge is under 3x the first status check.
slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 20
# SLURM's own log of each job (with its job id in the name): logs/slurm/rule_<rule>/<wildcards>/<jobid>.log
slurm-logdir: logs/slurm
slurm-keep-successful-logs: true
slurm-delete-logfiles-older-than: 0     # never delete old logs (0: keep)
# GPU: the rule that can use one asks for one in the plugin's terms (`gpu`: sbatch --gpus): the depth
# maps, with COLMAP's PatchMatch (mvs.backend auto or colmap, where pycolmap has CUDA). The learned
# features run on the CPU today (issue 22, "GPU where present").
# (profiles/slurm/ is this profile without these lines; tests/test_slurm.py checks they stay so.)
set-resources:
  mvs_depth:
    gpu: 1
