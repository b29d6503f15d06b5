"""The episode cap's plumbing: every rule that runs episodes (demos, distillation, selection, every
panel) passes the scale's cap for its task; the ceiling diagnostic runs at the paper's 1,800 steps;
the default scale keeps the paper's cap for the source tasks and at least 1,200 for the two-arm task.
A dry run of the whole DAG (`snakemake -n -p --forceall`, seconds), no job runs."""

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from alter.envs import scene

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = str(Path(sys.executable).with_name("snakemake"))
EPISODE_COMMANDS = ("demos", "distill", "evaluate", "select")


def shell_commands(scale: str) -> list[str]:
    run = subprocess.run(
        [SNAKEMAKE, "-n", "-p", "--forceall", "--nolock", "--cores", "2", "--config", f"scale={scale}"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    )  # fmt: skip
    lines = [line.strip().removeprefix("Shell command:").strip() for line in run.stdout.splitlines()]
    return [line for line in lines if line.startswith("alter ")]


def task_of(command: str) -> str:
    match = re.search(r"--task (\w+)", command)
    return match.group(1) if match else "place_wipe"  # `alter select` runs the coordination panel


@pytest.mark.parametrize("scale", ["smoke", "default", "paper-tiny"])
def test_every_episode_runs_under_the_scales_cap(scale):
    config = yaml.safe_load((ROOT / "workflow/config" / f"{scale}.yaml").read_text())
    caps = config["sim"]["max_steps"]
    eval_cap = (config.get("eval") or {}).get("max_steps")
    commands = [c for c in shell_commands(scale) if c.split()[1] in EPISODE_COMMANDS]
    seen = set()
    for command in commands:
        kind, task = command.split()[1], task_of(command)
        match = re.search(r"--max-steps (\d+)", command)
        assert match, f"no --max-steps in: {command}"
        expected = caps[task] if kind == "demos" or eval_cap is None else eval_cap  # rollouts: eval.max_steps
        if "/eval/ceiling/" in command:
            expected = eval_cap or scene.EPISODE_CAP
            kind = "ceiling"
        assert int(match.group(1)) == expected, command
        seen.add((kind, task))
    # demos of all three tasks, both distillations, selection, and panels of all three tasks
    assert {("demos", t) for t in caps} | {("distill", "place_return"), ("distill", "wipe_return")} <= seen
    assert {("select", "place_wipe"), ("ceiling", "place_wipe")} | {("evaluate", t) for t in caps} <= seen
    if scale == "default":
        assert eval_cap is None and caps["place_return"] == caps["wipe_return"] == scene.EPISODE_CAP == 1800
        assert caps["place_wipe"] >= 1200
