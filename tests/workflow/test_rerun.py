"""After the smoke DAG has run (`make smoke`): a repeated run does nothing, and changing one method's
setting reruns only what reads it. Dry runs only (seconds); `make workflow-check` runs this file.

The copy keeps the outputs' modification times and Snakemake's metadata, so the dry run in it sees
exactly what a rerun in the checkout would see.
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest
from checkout import SMOKE_OUTPUTS, tracked_copy

ROOT = Path(__file__).resolve().parents[2]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))

pytestmark = pytest.mark.skipif(
    not (ROOT / "results/smoke/metrics.json").exists(), reason="needs the smoke DAG's outputs (make smoke)"
)


def planned_jobs(workdir: Path, env: dict[str, str] | None = None) -> list[tuple[str, str]]:
    """(rule, wildcards) of every job `snakemake -n` would run in workdir."""
    run = subprocess.run(
        [SNAKEMAKE, "-n", "--cores", "2", "--config", "scale=smoke"],
        cwd=workdir, capture_output=True, text=True, check=True, env=env,
    )  # fmt: skip
    jobs, rule = [], None
    for line in run.stdout.splitlines():
        if match := re.match(r"^(?:local)?rule (\w+):", line):
            if rule is not None:
                jobs.append((rule, ""))
            rule = match.group(1)
        elif rule is not None and (match := re.match(r"^\s+wildcards: (.*)$", line)):
            jobs.append((rule, match.group(1)))
            rule = None
    if rule is not None:
        jobs.append((rule, ""))
    return jobs


@pytest.fixture(scope="module")
def copy(tmp_path_factory) -> Path:
    return tracked_copy(tmp_path_factory.mktemp("checkout"), SMOKE_OUTPUTS)


def test_a_completed_run_has_nothing_to_do(copy):
    assert planned_jobs(copy) == []


def test_changing_one_methods_setting_reruns_only_that_method(copy):
    config = copy / "workflow/config/smoke.yaml"
    original = config.read_text()
    assert "retention_weight" in original
    config.write_text(re.sub(r"retention_weight: [0-9.]+", "retention_weight: 0.5", original))
    try:
        jobs = planned_jobs(copy)
    finally:
        config.write_text(original)
    trained = {wildcards for rule, wildcards in jobs if rule == "adapt"}
    # lambda_ret is ALTER's only (and its variant's, ALTER-enc)
    assert {w.split(",")[0] for w in trained} == {"method=ALTER", "method=ALTER-enc"}
    rules = {rule for rule, _ in jobs}
    assert not rules & {"expert_demos", "collab_demos", "pretrain_base", "eval_base", "distill_replay"}
    # downstream of the ALTER runs: their selection and evaluations, then the report
    assert {"select_checkpoint", "eval_coord", "tables"} <= rules
    evaluated = {w for rule, w in jobs if rule in ("select_checkpoint", "eval_coord", "eval_source")}
    assert all("method=ALTER" in w for w in evaluated)


def test_one_methods_learning_rate_reruns_only_that_methods_runs(copy):
    config = copy / "workflow/config/smoke.yaml"
    original = config.read_text()
    assert re.search(r"^adapt:.*\n", original, re.M) and "  lr:" not in original
    config.write_text(re.sub(r"^(adapt:.*\n)", r"\1  lr: {FS: 0.003}\n", original, count=1, flags=re.M))
    try:
        jobs = planned_jobs(copy)
    finally:
        config.write_text(original)
    trained = {wildcards for rule, wildcards in jobs if rule == "adapt"}
    assert trained and all(w.startswith("method=FS,") for w in trained)  # the others keep train.lr


def test_a_new_data_version_remakes_the_demos_and_what_learns_from_them(copy):
    """Files written by older library code are remade: the demo rules carry DATA_VERSION."""
    import os

    layout = copy / "src/alter/data/layout.py"
    original = layout.read_text()
    assert "DATA_REVISION = " in original
    layout.write_text(
        re.sub(r"DATA_REVISION = (\d+)", lambda m: f"DATA_REVISION = {int(m[1]) + 1}", original)
    )
    try:  # the copy's library comes first on the path, ahead of the checkout's editable install
        jobs = planned_jobs(copy, env={**os.environ, "PYTHONPATH": str(copy / "src")})
    finally:
        layout.write_text(original)
    rules = {rule for rule, _ in jobs}
    assert {"expert_demos", "collab_demos", "pretrain_base", "distill_replay", "adapt", "tables"} <= rules
