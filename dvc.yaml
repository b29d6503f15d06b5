# DVC's view of the pipeline at the default scale: every stage runs Snakemake for its own outputs,
# so `dvc repro` and `snakemake --cores 2` compute the same files, and dvc.lock records the hash of
# every dependency, parameter and output. Outputs are `persist: true` because Snakemake decides what
# to rerun: DVC must not delete them before a run. Parameters come from workflow/config/default.yaml.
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
  tables:
    cmd: snakemake --cores 2 results/default/tables/hardware.tex results/default/tables/hardware.csv
    deps:
      - results/default/eval/hardware/summary.json
      - data/reference/paper.csv
      - src/alter/report/tables.py
      - src/alter/report/reference.py
    outs:
      - results/default/tables:
          persist: true
  figures:
    cmd: snakemake --cores 2 results/default/figures/hardware.pdf results/default/figures/hardware.png
    deps:
      - results/default/eval/hardware/summary.json
      - data/reference/paper.csv
      - src/alter/report/figures.py
    outs:
      - results/default/figures:
          persist: true
  metrics:
    cmd: snakemake --cores 2 results/default/metrics.json
    deps:
      - results/default/eval/hardware/summary.json
    params:
      - workflow/config/default.yaml:
    metrics:
      - results/default/metrics.json:
          cache: false
          persist: true
  paper:
    cmd: snakemake --cores 2 paper/build/default/alter-reproduction.pdf
    deps:
      - paper/alter-reproduction.tex
      - results/default/tables
      - results/default/figures
    outs:
      - paper/build/default/alter-reproduction.pdf:
          persist: true
