# Names and helpers shared by the rule files.
SOURCE_TASKS = ["place_return", "wipe_return"]


def episode_cap(task):
    """Evaluation episode cap: eval.max_steps when set, else the task's sim.max_steps."""
    return config["eval"]["max_steps"] or config["sim"]["max_steps"][task]
