"""Collect a scale's evaluation files into one structure the tables and figures read."""

import json
from pathlib import Path

from alter.errors import AlterError

SOURCE_TASKS = ("place_return", "wipe_return")
METHOD_ORDER = ("ALTER", "FS", "FT-mixed", "FT-multi")
SIZE_ORDER = ("XS", "S", "M", "L")


def run_size(method: str, primary_size: str) -> str:
    """Folder size of a main-study run: ALTER and FS carry the head size, the fine-tuning baselines none."""
    return primary_size if method in ("ALTER", "FS") else "full"


def primary_runs(runs: dict, primary_size: str) -> dict[int, list[tuple[str, dict]]]:
    """The main study by budget: {budget: [(method, run), ...]} in METHOD_ORDER."""
    budgets = sorted({budget for (_, size, budget) in runs if size in (primary_size, "full")})
    by_budget = {}
    for budget in budgets:
        keys = [(method, run_size(method, primary_size), budget) for method in METHOD_ORDER]
        by_budget[budget] = [(key[0], runs[key]) for key in keys if key in runs]
    return by_budget


def combined(first: dict, second: dict) -> dict:
    """Successes and episodes of two panels together (the combined source success)."""
    return {
        "successes": first["successes"] + second["successes"],
        "episodes": first["episodes"] + second["episodes"],
    }


def read_result(path: Path) -> dict:
    """A results JSON; AlterError naming the file (and the fix) when it is missing or corrupt."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise AlterError(f"{path}: results file not found; run the pipeline stage that makes it") from None
    except json.JSONDecodeError as error:
        raise AlterError(f"{path}: not valid JSON ({error.msg}); rerun its stage") from None


def collect_runs(results: str | Path, run_ids: list[str]) -> tuple[dict, dict]:
    """(runs, base) of the runs named METHOD/SIZE/BUDGET (the pipeline's list, not whatever is on disk).

    runs[(method, size, budget)] = {coordination, place_return, wipe_return, selection, train}.
    """
    results = Path(results)
    base = {task: read_result(results / "eval" / "base" / f"source_{task}.json") for task in SOURCE_TASKS}
    runs = {}
    for run_id in run_ids:
        try:
            method, size, budget = run_id.split("/")
        except ValueError:
            raise AlterError(f"run {run_id!r}: expected METHOD/SIZE/BUDGET, e.g. ALTER/L/20") from None
        folder = results / "eval" / method / size / budget
        run = {
            "coordination": read_result(folder / "coordination.json"),
            "selection": read_result(folder / "selection.json"),
            "train": read_result(results / "models" / method / size / budget / "train.json"),
        }
        for task in SOURCE_TASKS:
            run[task] = read_result(folder / f"source_{task}.json")
        runs[method, size, int(budget)] = run
    return runs, base
