# The two commands that do everything on a fresh machine:
#   make reproduce   set up, then run the whole pipeline at the default scale (snakemake --cores 2)
#   make test        set up, then lint + pytest + the smoke-scale pipeline
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SCALE ?= default
export MUJOCO_GL ?= egl
export PYTHONHASHSEED := 0
# Rules call `alter`, `snakemake` calls itself: the venv comes first on PATH.
export PATH := $(abspath $(BIN)):$(PATH)

.PHONY: setup reproduce test lint pytest smoke workflow-check notebooks report test-slow test-slurm gpu-check bench lock dag dvc-yaml pull

setup: $(STAMP)
	@requirements/system-packages.sh
	@requirements/system-packages.sh --tex
	@$(BIN)/alter check-render

# The venv is rebuilt only when the lock or the package metadata change: a second `make setup` is a no-op.
$(STAMP): environment.lock environment.cuda.lock pyproject.toml
	@requirements/system-packages.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python requirements/install.py
	$(BIN)/python -m pip install -q --no-deps --no-build-isolation -e .
	@touch $@

reproduce: setup
	$(BIN)/snakemake --cores 2 --config scale=$(SCALE)

test: setup lint pytest smoke workflow-check notebooks

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/snakefmt --check Snakefile workflow/rules
	$(BIN)/snakemake --lint --config scale=smoke

# The unit tests in two worker processes, a test file to each (pytest-xdist: its module fixtures are
# built once; each test runs torch on one thread, conftest.py).
# Exit code 5 means "no tests collected": that is a failure here, not a pass.
pytest: $(STAMP)
	@$(BIN)/pytest -q -n 2 --dist loadfile --ignore=tests/workflow || { rc=$$?; [ $$rc -ne 5 ] || echo "pytest collected no tests: that is a failure" >&2; exit $$rc; }

smoke: $(STAMP)
	$(BIN)/snakemake --cores 2 --config scale=smoke

# After the smoke DAG: a rerun is a no-op and one changed setting reruns only what reads it (dry runs).
workflow-check: smoke
	$(BIN)/pytest -q -p no:cacheprovider tests/workflow

# The notebooks, executed against the smoke outputs (their committed .ipynb carry no outputs).
notebooks: smoke
	cd notebooks && ALTER_SCALE=smoke ../$(BIN)/pytest --nbmake -q -p no:cacheprovider *.ipynb

# The HTML report of a finished run: figures, tables and metrics with captions, rule provenance, runtimes.
report: $(STAMP)
	@mkdir -p results/$(SCALE)
	$(BIN)/snakemake --cores 1 --config scale=$(SCALE) --report results/$(SCALE)/report.html

# The very slow tests, not part of `make test`: the paper-tiny DAG (the paper's architecture and RGB
# observations through every rule, tiny steps and panels) end to end in a copy of the checkout.
test-slow: $(STAMP)
	$(BIN)/pytest -q -p no:cacheprovider --very-slow tests/workflow/test_paper_tiny.py

# The smoke DAG through profiles/slurm on a one-node SLURM cluster on loopback (root, apt; ~0.5-2 min).
test-slurm: $(STAMP)
	bash tests/slurm/run.sh

# On a machine with a GPU: the one prepared GPU measurement (at most ~8 min on one GPU): paper-scale
# training steps/s of the base, ALTER-L and FS-L, chunk latency, a short two-arm panel, peak memory.
# `alter bench gpu-estimate` then reads its rates (README, "Scaling out"; alter.gpu_check).
# The throughput targets at the default scale, each ratio measured in this one run (an idle machine):
# the bare env, the policy's latency and adaptation step, two-arm panels of the base and of ALTER-L,
# one evaluation process against two (three rounds, the settings taking turns: medians of the
# rounds' own ratios where two settings are compared); then the table of targets.
# Needs a default run's base and ALTER-L (make reproduce, or make pull).
BENCH := results/bench
BENCH_BASE := results/default/models/base
BENCH_ALTER := results/default/models/ALTER/L/60/selected
bench: $(STAMP)
	@for p in $(BENCH_BASE) $(BENCH_ALTER); do test -e $$p/model.safetensors || \
		{ echo "$$p: no policy; run make reproduce (or make pull) first" >&2; exit 2; }; done
	$(BIN)/alter bench sim --tasks place_wipe --out $(BENCH)/sim.json
	$(BIN)/alter bench policy --scales default --head-sizes L --out $(BENCH)/policy.json
	$(BIN)/alter bench adapt --scale default --methods ALTER FT-mixed --size L --out $(BENCH)/adapt.json
	$(BIN)/alter bench panel-profile --policy $(BENCH_BASE) --task place_wipe --scale default \
		--episodes 16 --batch-episodes 16 --out $(BENCH)/panel_profile_base.json
	$(BIN)/alter bench panel-profile --policy $(BENCH_ALTER) --task place_wipe --scale default \
		--episodes 16 --batch-episodes 16 --out $(BENCH)/panel_profile_alter.json
	$(BIN)/alter bench eval-scaling --policy $(BENCH_BASE) --task place_wipe --scale default --episodes 8 \
		--workers 1 --batch-episodes 8 --repeats 3 --jobs 1 2 --out $(BENCH)/eval_scaling.json
	$(BIN)/alter bench summary --dir $(BENCH) --out $(BENCH)/summary.md

gpu-check: $(STAMP)
	$(BIN)/alter bench gpu-check --scale paper --device cuda --out results/bench/gpu.json

# Regenerate environment.lock and environment.cuda.lock from requirements/main.in.
lock: $(STAMP)
	$(BIN)/python requirements/lock.py $(BIN)/uv

# The DAG picture in the README (needs graphviz's `dot`).
dag: $(STAMP)
	$(BIN)/snakemake --rulegraph --config scale=default | dot -Tsvg > docs/dag.svg

# dvc.yaml from the Snakemake DAG of $(SCALE) (tests/test_dvc_yaml.py fails when the committed file differs).
dvc-yaml: $(STAMP)
	$(BIN)/alter dvc yaml --scale $(SCALE) --out dvc.yaml

# The results dvc.lock records, from the DVC remote, touched in the DAG's order: snakemake -n plans nothing.
pull: $(STAMP)
	$(BIN)/alter dvc pull --scale $(SCALE)
