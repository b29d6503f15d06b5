# Cluster execution through snakemake-executor-plugin-slurm (an optional extra, not in the lock:
# tests/slurm/run.sh installs it into a separate .venv-slurm layered on .venv), e.g.
#   snakemake --profile profiles/slurm --config scale=paper
# Each job runs `alter ...` from the shared checkout: the .venv must be visible on the compute nodes
# and first on PATH at submission (jobs inherit the submitting environment), or add `--sdm conda`
# to build workflow/envs/alter.yaml there. Rules declared `localrules` in the Snakefile (cheap
# summaries, tables, figures, the report) run on the submitting node.
# Set your partition and account below. `--default-resources` on the command line replaces this
# whole list (unset keys fall back to snakemake's defaults), so give all of them there; to change
# one rule only, use `--set-resources RULE:KEY=VALUE`, which keeps the rest.
# The plugin polls job states with `sacct` whenever that command exists, which needs slurmdbd
# accounting; on a cluster without it, add `--slurm-status-command squeue`.
executor: slurm
jobs: 64
latency-wait: 60
rerun-incomplete: true
printshellcmds: true
retries: 1
default-resources:
  slurm_partition: "cpu"
  slurm_account: "" # empty: the plugin guesses it from `sacct`, or submits without one
  runtime: 60 # minutes
  mem_mb: 8000
  cpus_per_task: 4
# GPU jobs: training (pretrain_base, adapt) and the rules that run the policy in simulation. At the
# paper scale one adaptation run is 900k steps; see README "Scaling out" for the job count.
set-resources:
  pretrain_base: {slurm_partition: "gpu", gpu: 1, cpus_per_task: 8, mem_mb: 32000, runtime: 2880}
  adapt: {slurm_partition: "gpu", gpu: 1, cpus_per_task: 8, mem_mb: 32000, runtime: 2880}
  distill_replay: {slurm_partition: "gpu", gpu: 1, cpus_per_task: 8, mem_mb: 16000, runtime: 240}
  select_checkpoint: {slurm_partition: "gpu", gpu: 1, cpus_per_task: 8, mem_mb: 16000, runtime: 480}
  eval_base: {slurm_partition: "gpu", gpu: 1, cpus_per_task: 8, mem_mb: 16000, runtime: 240}
  eval_coord: {slurm_partition: "gpu", gpu: 1, cpus_per_task: 8, mem_mb: 16000, runtime: 480}
  eval_source: {slurm_partition: "gpu", gpu: 1, cpus_per_task: 8, mem_mb: 16000, runtime: 240}
