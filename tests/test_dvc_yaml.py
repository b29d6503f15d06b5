"""The committed dvc.yaml is what Snakemake's DAG says (`alter dvc yaml`, make dvc-yaml): regenerated
here and compared byte for byte, then checked for the dependencies a hand-written file had lost.

About half a minute: the params are measured by changing each key of the scale's config in turn.
"""

import difflib
from pathlib import Path

import pytest
import yaml

from alter import dvc_pipeline

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def generated() -> tuple[str, str]:
    scale = dvc_pipeline.committed_scale(ROOT / "dvc.yaml")
    return scale, dvc_pipeline.dvc_yaml(ROOT, scale, dvc_pipeline.probe_workers())


@pytest.fixture(scope="module")
def stages(generated) -> dict:
    return yaml.safe_load(generated[1])["stages"]


def test_the_committed_dvc_yaml_is_what_the_dag_says(generated):
    scale, text = generated
    committed = (ROOT / "dvc.yaml").read_text()
    diff = "".join(
        difflib.unified_diff(committed.splitlines(True), text.splitlines(True), "dvc.yaml", "the DAG")
    )
    assert committed == text, f"regenerate it: make dvc-yaml SCALE={scale}\n{diff[:4000]}"


def test_every_rule_with_outputs_is_a_stage(stages):
    rules, _ = dvc_pipeline.read_dag(ROOT, "default")
    assert list(stages) == [rule.name for rule in rules]
    assert {"eval_ceiling", "figures", "metrics", "paper"} <= set(stages)


@pytest.mark.parametrize(
    ("stage", "needed"),
    [
        ("expert_demos", ["src/alter/experts/rollout.py", "src/alter/envs/tasks.py"]),  # the demo loop
        (
            "eval_base",
            ["src/alter/policy.py", "src/alter/models/dit.py", "src/alter/panels.py", "src/alter/rollout.py"],
        ),
        ("distill_replay", ["src/alter/envs/scene.py", "src/alter/policy.py", "src/alter/replay.py"]),
        ("select_checkpoint", ["src/alter/selection.py", "src/alter/panels.py", "src/alter/rollout.py"]),
        ("tables", ["src/alter/report/results.py", "src/alter/report/tables.py", "data/reference/paper.csv"]),
        ("hardware_trials", ["data/hardware/trials.csv", "src/alter/hardware.py"]),
    ],
)
def test_a_stage_depends_on_the_code_its_command_imports(stages, stage, needed):
    assert set(needed) <= set(stages[stage]["deps"])


def test_deps_are_files_git_tracks_or_stages_make(stages):
    tracked = dvc_pipeline.git_tracked(ROOT)
    made = {
        next(iter(o))
        for s in stages.values()
        for kind in ("outs", "metrics", "plots")
        for o in s.get(kind, [])
    }
    for stage in stages.values():
        assert all(dep in tracked or dep in made for dep in stage["deps"])
        assert not [dep for dep in stage["deps"] if "__pycache__" in dep or dep.endswith((".pyc", ".nbc"))]


def params(stages: dict, stage: str) -> list[str]:
    return stages[stage]["params"][0]["workflow/config/default.yaml"]


def test_params_are_the_keys_the_rule_reads(stages):
    assert {"model", "train", "eval", "seed"} <= set(
        params(stages, "pretrain_base")
    )  # eval: Snakemake hashes it
    assert "adapt.retention_weight" in params(stages, "adapt")
    assert "adapt.retention_weight" not in params(stages, "eval_coord")
    assert "panels.source_seed" in params(stages, "eval_base")
    assert not [key for key in params(stages, "expert_demos") if key.startswith(("adapt", "panels", "model"))]
    assert params(stages, "distill_replay").count("adapt.replay") == 1  # the section read whole


def test_metrics_are_tracked_by_git_and_outputs_persist(stages):
    assert stages["metrics"]["metrics"] == [{"results/default/metrics": {"cache": False, "persist": True}}]
    for stage in stages.values():
        assert all(options == {"persist": True} for out in stage.get("outs", []) for options in out.values())
