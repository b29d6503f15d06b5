# Names and helpers shared by the rule files.
import json

# in the demo / replay rules' and the eval rules' params: a new layout or panel format reruns them
from alter.data.layout import DATA_VERSION, PANEL_VERSION

# alter.envs.scene.EPISODE_CAP, not imported: building the DAG must not load robosuite
PAPER_EPISODE_CAP = 1800

SOURCE_TASKS = ["place_return", "wipe_return"]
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

# Settings an adaptation run of each method does not read (so changing them leaves its runs alone).
IGNORED_BY = {
    "ALTER": set(),
    "FS": {"retention_weight"},
    "FT-mixed": {"retention_weight"},
    "FT-multi": {"retention_weight", "replay_batch"},
}
# Keys of the adapt section that pick runs or feed other rules, not the training of one run.
RUN_PICKERS = {"size", "sizes", "ablation_budget", "budgets", "methods", "replay"}


def settings(*sections):
    """The named config sections as one JSON string: a rule parameter, so that Snakemake reruns a job
    whose settings changed (the alter commands read them from workflow/config/SCALE.yaml).
    """
    return json.dumps({name: config[name] for name in sections}, sort_keys=True)


def adapt_settings(wildcards):
    """The adapt settings one method's training reads (see IGNORED_BY)."""
    ignored = RUN_PICKERS | IGNORED_BY[wildcards.method]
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


# Adaptation runs: {method}/{size}/{budget}. ALTER and FS carry a head size (FS is matched to base +
# head); the fine-tuning baselines have none ("full"). The primary study trains every method at
# every budget with the main head size; the ablation adds ALTER and its matched FS at the other
# sizes at the ablation budget.
ADAPT = config["adapt"]


def run_size(method, size):
    return size if method in ("ALTER", "FS") else "full"


PRIMARY_RUNS = [
    f"{method}/{run_size(method, ADAPT['size'])}/{budget}"
    for method in ADAPT["methods"]
    for budget in ADAPT["budgets"]
]
ABLATION_RUNS = [
    f"{method}/{size}/{ADAPT['ablation_budget']}"
    for method in ("ALTER", "FS")
    if method in ADAPT["methods"]
    for size in ADAPT["sizes"]
    if size != ADAPT["size"]
]
RUNS = PRIMARY_RUNS + ABLATION_RUNS


def replay_inputs(wildcards):
    """Replay files of a run: none for FT-multi (two-arm demos only)."""
    if wildcards.method == "FT-multi":
        return []
    return expand(f"data/replay/{SCALE}/{{task}}.hdf5", task=SOURCE_TASKS)
