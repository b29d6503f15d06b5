# One machine with one GPU (README, "Scaling out", "One GPU workstation"), e.g.
#   snakemake --profile profiles/gpu-workstation --config scale=paper
# The paper scale's `device: auto` sends the training jobs (pretrain_base, adapt) to the GPU with
# --device auto; each asks for one unit of the `gpu` resource (workflow/rules/common.smk,
# TRAINING_GPUS), so with one unit here they take the GPU one at a time, while the evaluation,
# selection and replay jobs (no `gpu` resource) run their simulations on the CPU cores beside them.
# A scale with `device: cpu` (smoke, default) asks for no gpu units: it schedules as without this
# profile. With two GPUs, give `--resources gpu=2` and pin each job to its GPU yourself
# (CUDA_VISIBLE_DEVICES): Snakemake counts units, it does not assign devices.
# `--profile` replaces profiles/default, so its settings are repeated here.
cores: all
resources: [gpu=1]
rerun-incomplete: true
keep-going: false
printshellcmds: true
latency-wait: 10
