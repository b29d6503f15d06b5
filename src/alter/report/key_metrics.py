"""The key success rates as DVC metrics: one small flat JSON per panel, so that `dvc metrics show` prints
one row per panel (four columns) and `dvc metrics diff` one line per changed number.

Rows, under results/SCALE/metrics/ (git tracks the folder, so the numbers travel with each commit):
METHOD/SIZE/BUDGET/{coordination,place_return,wipe_return,source}.json for every adaptation run,
base/{place_return,wipe_return,source}.json, ceiling/PARTNER.json and hardware/METHOD/TASK.json.
`source` pools the two source panels (the retention table's combined success). Each row holds the
episodes (trials on hardware), the success rate and its 95 % Wilson interval, in percent to 0.1.
"""

from pathlib import Path

from alter.metrics import success_summary
from alter.report.results import SOURCE_TASKS, combined_source


def panel_row(successes: int, episodes: int) -> dict[str, float | int]:
    summary = success_summary(successes, episodes)
    low, high = summary["ci95"]
    return {
        "episodes": episodes,
        "success": round(summary["rate"], 1),
        "success_ci95_lower": round(low, 1),
        "success_ci95_upper": round(high, 1),
    }


def _row(result: dict) -> dict[str, float | int]:
    return panel_row(result["successes"], result["episodes"])


def key_metrics(hardware: dict, runs: dict, base: dict, ceiling: dict) -> dict[str, dict]:
    """{row name: panel_row} from the hardware summary, the runs and base of
    alter.report.results.collect_runs, and the ceiling panels by partner name."""
    rows = {}
    for method, tasks in hardware["summary"].items():
        for task, cell in tasks.items():
            rows[f"hardware/{method}/{task}"] = panel_row(cell["successes"], cell["trials"])
    if base:
        for task in SOURCE_TASKS:
            rows[f"base/{task}"] = _row(base[task])
        rows["base/source"] = _row(combined_source(base))
    for name, result in ceiling.items():
        rows[f"ceiling/{name}"] = _row(result)
    for (method, size, budget), run in runs.items():
        for panel in ("coordination", *SOURCE_TASKS):
            rows[f"{method}/{size}/{budget}/{panel}"] = _row(run[panel])
        rows[f"{method}/{size}/{budget}/source"] = _row(combined_source(run))
    return dict(sorted(rows.items()))


def write_key_metrics(rows: dict[str, dict], folder: Path, summary: Path, scale: str) -> None:
    """One JSON per row under `folder`, and all of them in `summary` (what the HTML report shows).
    The per-row files carry no checksum: they are DVC metrics, whose every key `dvc metrics show`
    prints as a column."""
    import json

    from alter.io import write_json_atomic, write_text_atomic

    for name, row in rows.items():
        write_text_atomic(Path(folder) / f"{name}.json", json.dumps(row, indent=2, sort_keys=True) + "\n")
    write_json_atomic(summary, {"scale": scale, "success_percent": rows})
