"""alter.dvc_pipeline's parts on small inputs: the values it tries, the sections it names, the modules
it finds behind a command, the rules it reads from a DAG; alter.report.key_metrics' rows."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from alter import dvc_pipeline
from alter.errors import AlterError

ROOT = Path(__file__).resolve().parents[1]


def test_variants_try_the_other_values_of_an_enum_first():
    enums = [["heun", "euler"], [10, 20]]
    assert dvc_pipeline._variants(True, enums) == [False]
    assert dvc_pipeline._variants("heun", enums)[0] == "euler"
    assert dvc_pipeline._variants(10, enums)[:2] == [20, 11]
    assert [2] in dvc_pipeline._variants([2, 3], enums)  # a list may lose its last item
    assert [2, 3] in dvc_pipeline._variants([2], enums)  # or gain one
    assert all(v is not None for v in dvc_pipeline._variants(None, enums))


def test_a_section_read_whole_is_named_once():
    config = {"model": {"depth": 1, "heads": 2}, "sim": {"robot": "Kinova3", "max_steps": {"a": 1, "b": 2}}}
    assert dvc_pipeline._collapse({"model.depth", "model.heads"}, config) == ["model"]
    assert dvc_pipeline._collapse({"model.depth", "sim.max_steps.a"}, config) == [
        "model.depth",
        "sim.max_steps.a",
    ]
    assert dvc_pipeline._collapse({"sim.robot", "sim.max_steps.a", "sim.max_steps.b"}, config) == ["sim"]


def test_the_code_of_a_command_is_what_it_imports():
    hardware = dvc_pipeline.code_files(ROOT, "alter hardware validate --log {input} --out {output}")
    assert {"src/alter/hardware.py", "src/alter/metrics.py", "src/alter/commands/hardware.py"} <= hardware
    assert "src/alter/cli.py" in hardware  # the CLI imports every command module to build its parser
    assert not {path for path in hardware if "/envs/" in path or path == "src/alter/policy.py"}
    demos = dvc_pipeline.code_files(ROOT, "alter demos --task {wildcards.task} --out {output} > {log} 2>&1")
    assert {"src/alter/experts/rollout.py", "src/alter/envs/tasks.py", "src/alter/data/store.py"} <= demos
    assert "src/alter/train.py" not in demos


def test_a_shell_without_a_known_alter_command_is_refused():
    with pytest.raises(AlterError, match="no alter command"):
        dvc_pipeline.code_files(ROOT, "alter no-such-command --out {output}")


TINY = """
rule all:
    input: "c.txt"

rule a:
    output: "a.txt"
    shell: "touch {output}"

rule b:
    input: "a.txt"
    output: "b.txt"
    shell: "touch {output}"

rule c:
    input: "b.txt", "source.txt"
    output: "c.txt"
    shell: "touch {output}"

rule extra:
    input: "a.txt"
    output: "extra.txt"
    shell: "touch {output}"
"""


def test_the_dag_holds_every_rule_without_wildcards(tmp_path):
    (tmp_path / "Snakefile").write_text(TINY)
    (tmp_path / "source.txt").write_text("input")
    rules, jobs = dvc_pipeline.read_dag(tmp_path, "smoke")
    assert [rule.name for rule in rules] == ["a", "b", "c", "extra"]  # `extra` is outside `all`
    assert {job.rule: job.inputs for job in jobs}["c"] == ("b.txt", "source.txt")


def test_check_names_the_file_and_the_fix(tmp_path):
    bad = tmp_path / "dvc.yaml"
    bad.write_text(yaml.safe_dump({"stages": {}}))
    run = subprocess.run(
        [sys.executable, "-m", "alter.cli", "dvc", "yaml", "--check", str(bad)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2
    assert run.stderr.count("\n") == 1 and str(bad) in run.stderr and "alter dvc yaml --scale" in run.stderr


def test_key_metrics_are_one_flat_row_per_panel():
    from alter.report.key_metrics import key_metrics

    panel = {"successes": 0, "episodes": 48}
    run = {"coordination": {"successes": 12, "episodes": 48}, "place_return": panel, "wipe_return": panel}
    hardware = {"summary": {"ALTER": {"coordination": {"successes": 18, "trials": 20, "rate": 90.0}}}}
    rows = key_metrics(hardware, {("ALTER", "L", 20): run}, {"place_return": panel, "wipe_return": panel}, {})
    assert rows["ALTER/L/20/coordination"] == {
        "episodes": 48,
        "success": 25.0,
        "success_ci95_lower": 14.9,
        "success_ci95_upper": 38.8,
    }
    assert rows["base/place_return"]["success_ci95_upper"] == 7.4  # 0/48: [0, 7.4] %, as in the tables
    assert rows["ALTER/L/20/source"]["episodes"] == 96  # the two source panels pooled
    assert rows["hardware/ALTER/coordination"]["episodes"] == 20
    assert all(isinstance(value, int | float) for row in rows.values() for value in row.values())
