"""Results as pandas DataFrames, for the notebooks: ours beside the paper's values."""

import json
from pathlib import Path

import pandas as pd

from alter.report.reference import load_reference


def hardware_frame(summary_path: str | Path, reference_path: str | Path) -> pd.DataFrame:
    """One row per (method, task): our successes/trials, rate and interval, and the paper's count."""
    summary = json.loads(Path(summary_path).read_text())["summary"]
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
    import h5py

    from alter.data.store import list_demos, validate

    validate(path, deep=False)
    rows = []
    with h5py.File(path, "r") as handle:
        for name in list_demos(path):
            attrs = handle["data"][name].attrs
            rows.append({
                "demo": name,
                "task": str(attrs["task"]),
                "mode": str(attrs["mode"]),
                "seed": int(attrs["seed"]),
                "length": int(attrs["length"]),
                "success": bool(attrs["success"]),
            })  # fmt: skip
    return pd.DataFrame(rows)
