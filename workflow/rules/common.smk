# Names and helpers shared by the rule files.
import json

# in the demo / replay rules' and the eval rules' params: a new layout or panel format reruns them
from alter.data.layout import DATA_VERSION, PANEL_VERSION

# the study's names (tasks, methods, sizes, run folders): alter.study, which loads neither robosuite nor torch
from alter.study import (
    COLLAB_TASK,
    FULL,
    METHOD_NAMES,
    METHODS,
    PAPER_EPISODE_CAP,
    RUN_PICKERS,
    SIZES,
    SOURCE_TASKS,
    scale_runs,
)

# The ceiling diagnostic's panels: the `alter evaluate` options that hand arms to the scripted expert
# and hide the partner's objects from the base's arms (names as in alter.report.tables.CEILING_PANELS).
CEILING_PARTNERS = {
    "base": "",
    "expert1": "--expert-agents 1",
    "expert0": "--expert-agents 0",
    "experts": "--expert-agents 0 1",
    "base_hidden": "--hide-partner-objects 0 1",
    "expert1_hidden": "--expert-agents 1 --hide-partner-objects 0",
    "expert0_hidden": "--expert-agents 0 --hide-partner-objects 1",
}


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


def episode_cap(task):
    """Evaluation episode cap: eval.max_steps when set, else the task's sim.max_steps."""
    return config["eval"]["max_steps"] or config["sim"]["max_steps"][task]


def ceiling_cap():
    """The ceiling diagnostic's cap: eval.max_steps when set, else the paper's 1,800 steps, so that its
    success-by-cap curve (alter bench caps) shows what a shorter two-arm cap costs."""
    return config["eval"]["max_steps"] or PAPER_EPISODE_CAP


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
