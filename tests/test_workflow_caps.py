"""The episode cap's plumbing: every rule that runs episodes (demos, distillation, selection, every
panel) gives its command the scale's cap for its task; the ceiling diagnostic runs at the paper's
1,800 steps; the default scale keeps the paper's cap for the source tasks and at least 1,200 for the
two-arm task. A dry run of the whole DAG (`snakemake -n -p --forceall`, seconds), no job runs; each
shell command is parsed by alter's own parser and its options filled from its --scale as the command
itself fills them."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from alter.cli import build_parser
from alter.commands.adapt import resolve_distill, resolve_select
from alter.commands.policy import resolve_panel
from alter.commands.sim import resolve_demos
from alter.envs import scene

RESOLVE = {
    "demos": resolve_demos,
    "distill": resolve_distill,
    "evaluate": resolve_panel,
    "select": resolve_select,
}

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


def resolved(command: str):
    """The options the command runs with: parsed, then filled from its --scale."""
    words = shlex.split(command.split(" > ")[0])
    args = build_parser().parse_args(words[1:])
    RESOLVE[words[1]](args)
    return args


@pytest.mark.parametrize("scale", ["smoke", "default", "paper-tiny"])
def test_every_episode_runs_under_the_scales_cap(scale):
    config = yaml.safe_load((ROOT / "workflow/config" / f"{scale}.yaml").read_text())
    caps = config["sim"]["max_steps"]
    eval_cap = (config.get("eval") or {}).get("max_steps")
    commands = [c for c in shell_commands(scale) if c.split()[1] in EPISODE_COMMANDS]
    seen = set()
    for command in commands:
        args = resolved(command)
        kind, task = command.split()[1], args.task
        assert re.search(rf"--scale {scale}\b", command), f"no --scale {scale} in: {command}"
        expected = caps[task] if kind == "demos" or eval_cap is None else eval_cap  # rollouts: eval.max_steps
        if "/eval/ceiling/" in command:
            expected = eval_cap or scene.EPISODE_CAP
            kind = "ceiling"
        assert args.max_steps == expected, command
        seen.add((kind, task))
    # demos of all three tasks, both distillations, selection, and panels of all three tasks
    assert {("demos", t) for t in caps} | {("distill", "place_return"), ("distill", "wipe_return")} <= seen
    assert {("select", "place_wipe"), ("ceiling", "place_wipe")} | {("evaluate", t) for t in caps} <= seen
    if scale == "default":
        assert eval_cap is None and caps["place_return"] == caps["wipe_return"] == scene.EPISODE_CAP == 1800
        assert caps["place_wipe"] >= 1200
