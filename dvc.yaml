# DVC's view of the pipeline at the default scale: every stage runs Snakemake for its own outputs,
# so `dvc repro` and `snakemake --cores 2` compute the same files, and dvc.lock records the hash of
# every dependency, parameter and output. Outputs are `persist: true` because Snakemake decides what
# to rerun: DVC must not delete them before a run. Parameters come from workflow/config/default.yaml.
stages:
  expert_demos:
    cmd: snakemake --cores 2 data/demos/default/source/place_return.hdf5 data/demos/default/source/wipe_return.hdf5
    deps:
      - src/alter/envs
      - src/alter/experts
      - src/alter/data/store.py
    params:
      - workflow/config/default.yaml:
          - sim
          - demos
    outs:
      - data/demos/default/source:
          persist: true
  collab_demos:
    cmd: snakemake --cores 2 data/demos/default/collab.hdf5
    deps:
      - src/alter/envs
      - src/alter/experts
      - src/alter/data/store.py
    params:
      - workflow/config/default.yaml:
          - sim
          - demos
    outs:
      - data/demos/default/collab.hdf5:
          persist: true
  pretrain_base:
    cmd: snakemake --cores 2 results/default/models/base/model.safetensors
    deps:
      - data/demos/default/source
      - src/alter/models
      - src/alter/data/sampler.py
      - src/alter/train.py
      - src/alter/policy.py
    params:
      - workflow/config/default.yaml:
          - seed
          - model
          - train
    outs:
      - results/default/models/base:
          persist: true
  eval_base:
    cmd: snakemake --cores 2 results/default/eval/base/source_place_return.json results/default/eval/base/source_wipe_return.json
    deps:
      - results/default/models/base
      - src/alter/rollout.py
      - src/alter/envs
    params:
      - workflow/config/default.yaml:
          - sim
          - eval
          - panels
    outs:
      - results/default/eval/base:
          persist: true
  distill_replay:
    cmd: snakemake --cores 2 data/replay/default/place_return.hdf5 data/replay/default/wipe_return.hdf5
    deps:
      - results/default/models/base
      - src/alter/rollout.py
    params:
      - workflow/config/default.yaml:
          - adapt.replay
    outs:
      - data/replay/default:
          persist: true
  adaptation:
    cmd: snakemake --cores 2 --until eval_coord eval_source
    deps:
      - results/default/models/base
      - data/demos/default/collab.hdf5
      - data/replay/default
      - src/alter/methods.py
      - src/alter/models/residual.py
      - src/alter/models/sizing.py
      - src/alter/train.py
      - src/alter/rollout.py
    params:
      - workflow/config/default.yaml:
          - adapt
          - panels
    outs:
      - results/default/models/ALTER:
          persist: true
      - results/default/models/FS:
          persist: true
      - results/default/models/FT-mixed:
          persist: true
      - results/default/models/FT-multi:
          persist: true
      - results/default/eval/ALTER:
          persist: true
      - results/default/eval/FS:
          persist: true
      - results/default/eval/FT-mixed:
          persist: true
      - results/default/eval/FT-multi:
          persist: true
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
    cmd: snakemake --cores 2 --until tables
    deps:
      - results/default/eval
      - data/reference/paper.csv
      - src/alter/report/tables.py
      - src/alter/report/reference.py
    outs:
      - results/default/tables:
          persist: true
  figures:
    cmd: snakemake --cores 2 --until figures
    deps:
      - results/default/eval
      - data/reference/paper.csv
      - src/alter/report/figures.py
    outs:
      - results/default/figures:
          persist: true
  metrics:
    cmd: snakemake --cores 2 results/default/metrics.json
    deps:
      - results/default/eval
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
