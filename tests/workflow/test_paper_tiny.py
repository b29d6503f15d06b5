"""The paper-tiny scale end to end: the paper's architecture and RGB observations through every rule
of the DAG, on CPU, in a fresh copy of this checkout (`workflow/config/paper-tiny.yaml`: the paper's
model and 128 x 128 cameras, with tiny demo counts, steps and panels).

The default scale runs the state path only, so this is what proves the RGB path of every rule: demos
that record 128 x 128 frames, the ResNet-18 (width 64) base on rgb + proprio, every method at every
head size (ALTER's head with its own image CNN, the parameter-matched FS), distillation, selection,
every panel (the ceiling's hidden-partner panels re-render the hidden arm's camera), then the tables,
figures, metrics and the LaTeX report. The run has to finish, leave nothing to do, run every rule,
and its files have to say RGB and the paper's encoder and trunk.

Very slow (the whole DAG, 71 jobs; its time is in the README's Scales table): only `make test-slow`
(`pytest --very-slow`) runs it. The copy runs the library this checkout installed (`.venv`).
"""

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
import yaml
from checkout import ROOT, tracked_copy

from alter.config import load_config
from alter.report.paper import tex_available

BIN = Path(sys.executable).parent
SNAKEMAKE = str(BIN / "snakemake")
SCALE = "paper-tiny"
COMMAND = [SNAKEMAKE, "--cores", "2", "--config", f"scale={SCALE}"]
TIMEOUT_S = 4 * 3600  # measured well under this on 2 shared cores (README); a hang fails, not blocks
TABLES = ["hardware", "coordination", "subgoals", "retention", "head_size", "ceiling"]
FIGURES = ["hardware", "coordination", "retention", "head_size", "learning_curves"]
PANELS = ["selection", "coordination", "source_place_return", "source_wipe_return"]
CEILING = ["base", "expert1", "expert0", "experts", "base_hidden", "expert1_hidden", "expert0_hidden"]


def environment() -> dict[str, str]:
    return {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}"}


@pytest.fixture(scope="module")
def config() -> dict:
    return load_config(SCALE)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, str]:
    """The paper-tiny DAG run to the end in a copy of the checkout: (the copy, Snakemake's output)."""
    work = tracked_copy(tmp_path_factory.mktemp("checkout"))
    scale_file = f"workflow/config/{SCALE}.yaml"
    if not (work / scale_file).exists():  # until it is committed, git does not list it
        shutil.copy2(ROOT / scale_file, work / scale_file)
    start = time.monotonic()
    done = subprocess.run(COMMAND, cwd=work, env=environment(), capture_output=True, text=True,
                          timeout=TIMEOUT_S)  # fmt: skip
    output = done.stdout + done.stderr
    print(f"paper-tiny DAG: {time.monotonic() - start:.0f} s, exit {done.returncode}")
    assert done.returncode == 0, f"the paper-tiny DAG failed:\n{output[-6000:]}"
    return work, output


def runs(config: dict) -> list[str]:
    """{method}/{size}/{budget} of every adaptation run, as workflow/rules/common.smk names them."""
    adapt = config["adapt"]
    size = lambda method, s: s if method in ("ALTER", "FS") else "full"  # noqa: E731
    primary = [f"{m}/{size(m, adapt['size'])}/{b}" for m in adapt["methods"] for b in adapt["budgets"]]
    ablation = [
        f"{m}/{s}/{adapt['ablation_budget']}"
        for m in ("ALTER", "FS")
        for s in adapt["sizes"]
        if s != adapt["size"]
    ]
    return primary + ablation


def test_the_scale_is_the_papers_architecture_on_rgb(config):
    """What the check is for: the paper scale's model, sampler and methods, images at the paper's size."""
    paper = load_config("paper")
    assert config["model"] == paper["model"]
    assert config["model"]["obs_keys"] == ["rgb", "proprio"] and "rgb" in config["sim"]["obs"]
    assert config["sim"]["image_size"] == config["model"]["image_size"] == 128
    assert {k: config["eval"][k] for k in ("sampler", "replan_every")} == {
        k: paper["eval"][k] for k in ("sampler", "replan_every")
    }
    assert config["adapt"]["methods"] == paper["adapt"]["methods"]
    assert config["adapt"]["sizes"] == paper["adapt"]["sizes"]
    assert len(runs(config)) == 4 + 2 * (len(paper["adapt"]["sizes"]) - 1)  # every method, every head size


@pytest.mark.slow
@pytest.mark.very_slow
def test_every_rule_ran_and_nothing_is_left(run):
    work, output = run
    sources = [work / "Snakefile", *sorted((work / "workflow/rules").glob("*.smk"))]
    rules = {name for path in sources for name in re.findall(r"^rule (\w+):", path.read_text(), re.M)}
    rules.discard("all")
    if not tex_available():
        rules.discard("paper")
    finished = set(re.findall(r"Finished jobid: \d+ \(Rule: (\w+)\)", output))
    assert rules and rules <= finished, f"rules that did not run: {sorted(rules - finished)}"
    again = subprocess.run([*COMMAND, "-n"], cwd=work, env=environment(), capture_output=True, text=True,
                           check=True)  # fmt: skip
    assert "Nothing to be done" in again.stdout + again.stderr


@pytest.mark.slow
@pytest.mark.very_slow
def test_every_table_figure_metric_and_panel_exists(run, config):
    work, _ = run
    results = work / "results" / SCALE
    expected = [results / "tables" / f"{t}.{ext}" for t in TABLES for ext in ("csv", "tex")]
    expected += [results / "figures" / f"{f}.{ext}" for f in FIGURES for ext in ("png", "pdf")]
    expected += [results / "metrics.json", results / "eval/hardware/summary.json"]
    expected += [results / "eval" / r / f"{p}.json" for r in runs(config) for p in PANELS]
    expected += [results / f"eval/base/source_{t}.json" for t in ("place_return", "wipe_return")]
    expected += [results / f"eval/ceiling/{p}.json" for p in CEILING]
    if tex_available():
        expected.append(work / f"paper/build/{SCALE}/alter-reproduction.pdf")
    missing = [str(p.relative_to(work)) for p in expected if not p.is_file() or not p.stat().st_size]
    assert not missing, missing
    metrics = results / "metrics"
    assert all((metrics / r / "coordination.json").is_file() for r in runs(config))  # a DVC metric per run
    assert {p.stem for p in (metrics / "ceiling").glob("*.json")} == set(CEILING)
    head_sizes = (results / "tables/head_size.csv").read_text()
    assert all(size in head_sizes for size in config["adapt"]["sizes"])  # the whole head-size ablation


@pytest.mark.slow
@pytest.mark.very_slow
def test_the_demos_and_replay_hold_the_papers_images(run):
    work, _ = run
    files = [*sorted((work / "data/demos" / SCALE).rglob("*.hdf5"))]
    files += sorted((work / "data/replay" / SCALE).glob("*.hdf5"))
    assert len(files) == 5  # two source tasks, the two-arm demos, two replay files
    for path in files:
        with h5py.File(path, "r") as handle:
            obs = handle["data/demo_0/obs"]
            images = [name for name in obs if name.endswith("_rgb")]
            assert images, f"{path}: no images"
            for name in images:
                assert obs[name].shape[1:] == (128, 128, 3) and obs[name].dtype == "uint8", (path, name)
        assert ("agent1_rgb" in images) == (path.name == "collab.hdf5"), path  # two arms in the two-arm demos


@pytest.mark.slow
@pytest.mark.very_slow
def test_every_model_reads_rgb_with_the_papers_encoder(run, config):
    work, _ = run
    models = work / "results" / SCALE / "models"
    paper = {k: v for k, v in config["model"].items() if k not in ("proprio_dim", "state_dim")}
    base = json.loads((models / "base/config.json").read_text())
    assert base["scale"] == SCALE
    assert {k: base["model"][k] for k in paper} == paper  # proprio_dim comes from the data
    configs = [models / r / name / "config.json" for r in runs(config) for name in (".", "selected")]
    assert all(path.is_file() for path in configs), [str(p) for p in configs if not p.is_file()]
    for path in configs:
        saved = json.loads(path.read_text())
        model = saved["model"]
        assert model["obs_keys"] == ["rgb", "proprio"], path
        assert model["image_size"] == 128 and model["resnet_width"] == 64, path
        if saved.get("kind") == "ALTER":  # the frozen base is the paper's; the head has its own CNN
            assert {k: model[k] for k in paper} == paper and saved["head"]["cnn_channels"], path


@pytest.mark.slow
@pytest.mark.very_slow
def test_every_panel_ran_on_images(run, config):
    work, _ = run
    panels = sorted((work / "results" / SCALE / "eval").rglob("*.json"))
    panels = [p for p in panels if "hardware" not in p.parts]
    assert len(panels) == 4 * len(runs(config)) + 2 + len(CEILING)
    for path in panels:
        panel = json.loads(path.read_text())
        assert panel["eval"] == config["eval"], path  # the scale's sampler, as every policy saved it
        if path.name == "selection.json":  # every saved EMA checkpoint on the selection panel
            steps = config["adapt"]["steps"] // config["adapt"]["checkpoint_every"]
            assert len(panel["checkpoints"]) == steps, path
        else:
            assert "rgb" in panel["env"]["obs"] and panel["env"]["image_size"] == 128, path
    hidden = json.loads((work / "results" / SCALE / "eval/ceiling/base_hidden.json").read_text())
    assert hidden["hide_partner"] == [0, 1]


def test_the_scale_file_comments_each_departure_from_the_paper():
    """Each value that differs from paper.yaml has a comment naming the paper's value ("paper ..."): on
    its line, on the line above, or on its section's line."""
    text = (ROOT / f"workflow/config/{SCALE}.yaml").read_text()
    lines = text.splitlines()
    paper = yaml.safe_load((ROOT / "workflow/config/paper.yaml").read_text())

    def differing(tiny, theirs, path=()):
        for key, value in tiny.items():
            if isinstance(value, dict) and isinstance(theirs.get(key), dict):
                yield from differing(value, theirs[key], (*path, key))
            elif theirs.get(key) != value and key != "scale":
                yield (*path, key)

    def says_paper(line: str) -> bool:
        return "#" in line and "paper" in line.split("#", 1)[1]

    found = list(differing(yaml.safe_load(text), paper))
    assert found  # tiny steps and panels
    for path in found:
        section = next(i for i, line in enumerate(lines) if line.startswith(f"{path[0]}:"))
        key = re.compile(rf"(^|[\s{{,]){re.escape(path[-1])}:")
        index = next(i for i in range(section, len(lines)) if key.search(lines[i]))
        near = {lines[index], lines[index - 1], lines[section]}
        assert any(map(says_paper, near)), f"{'.'.join(path)}: no 'paper ...' comment near {lines[index]!r}"
