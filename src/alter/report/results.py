"""Collect a scale's evaluation files into one structure the tables and figures read."""

from pathlib import Path

from alter.errors import AlterError
from alter.io import read_json
from alter.study import FULL, METHOD_NAMES, SOURCE_TASKS, run_size


def primary_runs(runs: dict, primary_size: str) -> dict[int, list[tuple[str, dict]]]:
    """The main study by budget: {budget: [(method, run), ...]} in the study's order (alter.study.METHOD_NAMES)."""
    budgets = sorted({budget for (_, size, budget) in runs if size in (primary_size, FULL)})
    by_budget = {}
    for budget in budgets:
        keys = [(method, run_size(method, primary_size), budget) for method in METHOD_NAMES]
        by_budget[budget] = [(key[0], runs[key]) for key in keys if key in runs]
    return by_budget


def combined(*panels: dict) -> dict:
    """Successes and episodes of panels together."""
    return {
        "successes": sum(panel["successes"] for panel in panels),
        "episodes": sum(panel["episodes"] for panel in panels),
    }


def combined_source(run: dict) -> dict:
    """The combined source success of a run (or the base): its source-task panels together."""
    return combined(*(run[task] for task in SOURCE_TASKS))


_COUNT = {"type": "integer", "minimum": 0}
_SUBGOALS = {
    "type": "object",
    "required": ["episodes"],
    "properties": {"episodes": _COUNT},
    "additionalProperties": {
        "anyOf": [
            _COUNT,
            {
                "type": "object",
                "required": ["median", "mean"],
                "properties": {"median": {"type": "number"}, "mean": {"type": "number"}},
            },
        ]
    },
}
_EPISODE = {
    "type": "object",
    "required": ["success", "length"],
    "properties": {"success": {"type": "boolean"}, "length": _COUNT, "subgoals": {"type": "object"}},
}
_CELL = {
    "type": "object",
    "required": ["successes", "trials", "rate", "ci95"],
    "properties": {
        "successes": _COUNT,
        "trials": _COUNT,
        "rate": {"type": "number"},
        "ci95": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
    },
}
# What the tables, figures and metrics read of each kind of results file (other fields are free).
SCHEMAS = {
    "panel": {
        "type": "object",
        "required": ["successes", "episodes"],
        "properties": {
            "successes": _COUNT,
            "episodes": {"type": "integer", "minimum": 1},
            "task": {"type": "string"},
            "subgoals": {"anyOf": [_SUBGOALS, {"type": "object", "maxProperties": 0}]},
            "per_episode": {"type": "array", "items": _EPISODE},
            "eval": {"type": "object", "properties": {"max_steps": {"type": "integer", "minimum": 1}}},
        },
    },
    "selection": {
        "type": "object",
        "required": ["episodes", "chosen", "checkpoints"],
        "properties": {
            "episodes": {"type": "integer", "minimum": 1},
            "chosen": {"type": "object", "required": ["step"], "properties": {"step": _COUNT}},
            "checkpoints": {
                "type": "array",
                "minItems": 1,
                "items": {
                    "type": "object",
                    "required": ["step", "successes"],
                    "properties": {
                        "step": _COUNT,
                        "successes": _COUNT,
                        "subgoals": {"anyOf": [_SUBGOALS, {"type": "object", "maxProperties": 0}]},
                    },
                },
            },
        },
    },
    "train": {
        "type": "object",
        "required": ["trainable_parameters", "total_parameters"],
        "properties": {"trainable_parameters": _COUNT, "total_parameters": {"type": "integer", "minimum": 1}},
    },
    "hardware": {
        "type": "object",
        "required": ["summary"],
        "properties": {
            "summary": {
                "type": "object",
                "additionalProperties": {"type": "object", "additionalProperties": _CELL},
            },
            "transcribed_from_paper": {"type": "boolean"},
        },
    },
}
FIX = "rerun the pipeline stage that makes it (delete it first if it is damaged)"


def result_kind(data: dict) -> str | None:
    """The kind of a results file by the fields it holds (None: not one the report reads)."""
    if "chosen" in data or "checkpoints" in data:
        return "selection"
    if "trainable_parameters" in data or "total_parameters" in data:
        return "train"
    if "summary" in data:
        return "hardware"
    if "successes" in data or "per_episode" in data:
        return "panel"
    return None


def _consistency_problem(kind: str, data: dict) -> str | None:
    """Constraints between fields the tables rely on that a schema cannot state."""
    if kind == "panel":
        if data["successes"] > data["episodes"]:
            return f"successes = {data['successes']} > episodes = {data['episodes']}"
        episodes = data.get("per_episode")
        if episodes is not None and len(episodes) != data["episodes"]:
            return f"per_episode holds {len(episodes)} episodes, episodes = {data['episodes']}"
        if episodes is not None and sum(e["success"] for e in episodes) != data["successes"]:
            return f"per_episode holds {sum(e['success'] for e in episodes)} successes, successes = {data['successes']}"
    if kind == "selection":
        steps = [point["step"] for point in data["checkpoints"]]
        if data["chosen"]["step"] not in steps:
            return f"chosen.step = {data['chosen']['step']} is none of the checkpoints' steps {sorted(steps)}"
        for point in data["checkpoints"]:
            if point["successes"] > data["episodes"]:
                return f"checkpoint {point['step']}: successes = {point['successes']} > episodes = {data['episodes']}"
    if kind == "train" and data["trainable_parameters"] > data["total_parameters"]:
        return "trainable_parameters > total_parameters"
    return None


def check_result(path: Path, data: dict, kind: str | None = None) -> str:
    """Check the fields the report reads of a results file of `kind` (default: by its fields); its kind."""
    import jsonschema

    kind = kind or result_kind(data)
    if kind is None:
        raise AlterError(
            f"{path}: not a results file the report reads (no successes, chosen, summary ...); {FIX}"
        )
    for error in jsonschema.Draft202012Validator(SCHEMAS[kind]).iter_errors(data):
        key = ".".join(str(part) for part in error.absolute_path) or "(top level)"
        shown = repr(error.instance)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise AlterError(f"{path}: {kind} file, key {key} = {shown}: {error.message[:120]}; {FIX}")
    problem = _consistency_problem(kind, data)
    if problem:
        raise AlterError(f"{path}: {kind} file, {problem}; {FIX}")
    return kind


def read_result(path: Path, kind: str | None = None) -> dict:
    """A results JSON, its checksum and the fields the report reads checked; AlterError naming the file
    (and the fix) when it is missing, damaged or of the wrong shape. `kind`: panel, selection, train
    or hardware (default: told by its fields)."""
    data = read_json(path, fix=FIX)
    check_result(Path(path), data, kind)
    return data


def collect_runs(results: str | Path, run_ids: list[str]) -> tuple[dict, dict]:
    """(runs, base) of the runs named METHOD/SIZE/BUDGET (the pipeline's list, not whatever is on disk).

    runs[(method, size, budget)] = {coordination, place_return, wipe_return, selection, train}.
    """
    results = Path(results)
    base = {
        task: read_result(results / "eval" / "base" / f"source_{task}.json", "panel") for task in SOURCE_TASKS
    }
    runs = {}
    for run_id in run_ids:
        try:
            method, size, budget = run_id.split("/")
        except ValueError:
            raise AlterError(f"run {run_id!r}: expected METHOD/SIZE/BUDGET, e.g. ALTER/L/20") from None
        folder = results / "eval" / method / size / budget
        run = {
            "coordination": read_result(folder / "coordination.json", "panel"),
            "selection": read_result(folder / "selection.json", "selection"),
            "train": read_result(results / "models" / method / size / budget / "train.json", "train"),
        }
        for task in SOURCE_TASKS:
            run[task] = read_result(folder / f"source_{task}.json", "panel")
        runs[method, size, int(budget)] = run
    return runs, base
