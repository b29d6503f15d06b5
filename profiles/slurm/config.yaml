# Cluster execution through snakemake-executor-plugin-slurm (an optional extra, not in the lock):
#   .venv/bin/pip install 'snakemake-executor-plugin-slurm>=1'
#   snakemake --profile profiles/slurm --config scale=paper
# Each job runs `alter ...` from the shared checkout: the .venv must be visible on the compute nodes
# (or add `--sdm conda` to build workflow/envs/alter.yaml there). Set your partition and account
# below or with --default-resources. Rules declared `localrules` in the Snakefile (cheap summaries,
# tables, figures, the report) run on the submitting node.
executor: slurm
jobs: 64
latency-wait: 60
rerun-incomplete: true
printshellcmds: true
retries: 1
default-resources:
  slurm_partition: "cpu"
  slurm_account: ""
  runtime: 60
  mem_mb: 8000
  cpus_per_task: 4
# GPU jobs: training and evaluation (rules added by later stages are listed as they land).
set-resources: {}
