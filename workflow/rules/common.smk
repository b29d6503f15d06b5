# Names and helpers shared by the rule files.
import json

# in the demo / replay rules' and the eval rules' params: a new layout or panel format reruns them
from alter.data.layout import DATA_VERSION, PANEL_VERSION

# the study's names (tasks, methods, sizes, run folders): alter.study, which loads neither robosuite nor torch
from alter.config import demo_options, panel_options, replay_options
from alter.study import (
    CEILING_PARTNERS,
    COLLAB_TASK,
    FULL,
    METHOD_NAMES,
    METHODS,
    RUN_PICKERS,
    SIZES,
    SOURCE_TASKS,
    scale_runs,
)


def settings(*sections):
    """The named config sections as one JSON string: a rule parameter, so that Snakemake reruns a job
    whose settings changed (the alter commands read them from workflow/config/SCALE.yaml).
    """
    return json.dumps({name: config[name] for name in sections}, sort_keys=True)


def adapt_settings(wildcards):
    """The adapt settings one method's training reads (alter.study.Method.ignored_settings)."""
    ignored = RUN_PICKERS | METHODS[wildcards.method].ignored_settings()
    section = {k: v for k, v in config["adapt"].items() if k not in ignored}
    # only this method's own learning rate (adapt.lr maps methods to rates), and none when unset
    rate = section.pop("lr", {}).get(wildcards.method)
    if rate is not None:
        section["lr"] = rate
    return json.dumps(section, sort_keys=True)


def options_param(options, task=None):
    """A rule parameter holding what a job's `--scale` gives it (alter.config's demo_options,
    replay_options or a panel's panel_options) as JSON: Snakemake reruns a job whose settings changed.
    `task`: a fixed task, else the job's {task} wildcard."""

    def param(wildcards):
        return json.dumps(
            options(config, task or wildcards.task), sort_keys=True, default=list
        )

    return param


def panel_param(panel, task=None):
    """options_param of one of the protocol's evaluation panels (alter.study.PANELS)."""
    return options_param(lambda cfg, t: panel_options(cfg, panel, t), task)


# The training jobs' device (config `device`, their --device) and the `gpu` resource units each asks
# for: none on the CPU, so a CPU run schedules as before; one otherwise, so that
# `--resources gpu=1` (profiles/gpu-workstation) runs them one at a time.
DEVICE = config["device"]
TRAINING_GPUS = 0 if DEVICE == "cpu" else 1


# Every evaluation panel runs the same command: its policy, task and panel (and the ceiling's
# partner) name it, and the scale's config gives the rest (alter.config.panel_options).
EVALUATE = (
    "alter evaluate --policy {params.policy} --task {params.task} --scale {params.scale}"
    " --panel {params.panel} {params.partner} --out {output} > {log} 2>&1"
)


# Adaptation runs: {method}/{size}/{budget} (alter.study.run_id). The primary study trains every
# method at every budget with the main head size; the ablation adds ALTER and its matched FS at the
# other sizes at the ablation budget.
ADAPT = config["adapt"]
RUNS = scale_runs(ADAPT)
# the evaluation files of each run (results/SCALE/eval/RUN/PANEL.json)
RUN_PANELS = ["coordination", "selection", *(f"source_{task}" for task in SOURCE_TASKS)]


def replay_inputs(wildcards):
    """Replay files of a run: none for a method without the replay stream (FT-multi)."""
    if not METHODS[wildcards.method].uses_replay:
        return []
    return expand(f"data/replay/{SCALE}/{{task}}.hdf5", task=SOURCE_TASKS)


# The files the tables, the figures and the metrics read (report_inputs picks each rule's).
REPORT_INPUTS = {
    "hardware": f"{RESULTS}/eval/hardware/summary.json",
    "reference": "data/reference/paper.csv",
    "runs": expand(
        f"{RESULTS}/eval/{{run}}/{{panel}}.json", run=RUNS, panel=RUN_PANELS
    ),
    "base": expand(f"{RESULTS}/eval/base/source_{{task}}.json", task=SOURCE_TASKS),
    "ceiling": expand(
        f"{RESULTS}/eval/ceiling/{{partner}}.json", partner=CEILING_PARTNERS
    ),
}


def report_inputs(*names):
    return {name: REPORT_INPUTS[name] for name in names}
