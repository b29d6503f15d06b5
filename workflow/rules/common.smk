# Names and helpers shared by the rule files.
SOURCE_TASKS = ["place_return", "wipe_return"]


def episode_cap(task):
    """Evaluation episode cap: eval.max_steps when set, else the task's sim.max_steps."""
    return config["eval"]["max_steps"] or config["sim"]["max_steps"][task]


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
