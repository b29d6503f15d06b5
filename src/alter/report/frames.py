"""Results as pandas DataFrames, for the notebooks: ours beside the paper's values."""

from pathlib import Path

import pandas as pd

from alter.report.reference import load_reference
from alter.report.results import read_result


def hardware_frame(summary_path: str | Path, reference_path: str | Path) -> pd.DataFrame:
    """One row per (method, task): our successes/trials, rate and interval, and the paper's count."""
    summary = read_result(Path(summary_path), "hardware")["summary"]
    reference = load_reference(reference_path)
    rows = []
    for method, tasks in summary.items():
        for task, cell in tasks.items():
            paper = reference.get(("hardware", method, 0 if method == "Base" else 69, f"{task}_success"))
            rows.append({
                "method": method,
                "task": task,
                "successes": cell["successes"],
                "trials": cell["trials"],
                "rate": cell["rate"],
                "ci95_low": cell["ci95"][0],
                "ci95_high": cell["ci95"][1],
                "paper": paper.text() if paper else None,
            })  # fmt: skip
    return pd.DataFrame(rows).sort_values(["task", "method"]).reset_index(drop=True)


def episodes_frame(path: str | Path) -> pd.DataFrame:
    """One row per stored episode: index, task, mode, seed, length, success (attributes only)."""
    from alter.data.store import demo_attributes

    rows = [
        {"demo": name, "task": attrs["task"], "mode": attrs["mode"], "seed": int(attrs["seed"]),
         "length": attrs["length"], "success": attrs["success"]}
        for name, attrs in demo_attributes(path)  # their checksums verified
    ]  # fmt: skip
    return pd.DataFrame(rows)
