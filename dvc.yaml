# DVC's view of the pipeline at the default scale: every stage runs Snakemake for its own outputs,
# so `dvc repro` and `snakemake --cores 2` compute the same files. dvc.lock records the hash of every
# dependency, parameter and output. Outputs are `persist: true` because Snakemake decides what to
# rerun: DVC must not delete them before a run. Params come from workflow/config/default.yaml.
stages:
  hardware_trials:
    cmd: snakemake --cores 2 results/default/eval/hardware/summary.json
    deps:
      - data/hardware/trials.csv
      - src/alter/hardware.py
      - src/alter/commands/hardware.py
    outs:
      - results/default/eval/hardware/summary.json:
          persist: true
