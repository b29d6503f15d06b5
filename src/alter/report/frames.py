"""Results as pandas DataFrames, for the notebooks: ours beside the paper's values.

`load_results` reads a results folder (results/SCALE) with the readers the tables use, noting what it
could not read instead of failing; each *_frame function turns one table of `alter.report.tables`
into a tidy frame (one row per measured cell), so its counts, rates and intervals are the table's.
A frame with nothing to show is empty and carries the reason in `frame.attrs["note"]`; `show`
displays that one line instead of an empty table.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from alter.errors import AlterError
from alter.report import tables
from alter.report.reference import hardware_key, load_reference
from alter.report.results import read_result
from alter.study import BASE, SOURCE_TASKS, run_size, scale_runs

MEASURE_COLUMNS = ["successes", "episodes", "rate", "ci95_low", "ci95_high", "paper"]


class Note(str):
    """A message that a notebook shows as plain text, without quotes."""

    def __repr__(self) -> str:
        return str(self)


@dataclass
class Results:
    """One results folder as the tables read it; `notes`: one line per file or table that could not be read."""

    folder: Path
    scale: str
    primary_size: str
    ablation_budget: int
    run_ids: list[str]
    reference: dict
    runs: dict = field(default_factory=dict)  # as alter.report.results.collect_runs
    base: dict | None = None
    ceiling: dict = field(default_factory=dict)  # {panel name: panel}
    hardware: dict | None = None
    notes: list[str] = field(default_factory=list)


def run_ids(config: dict) -> list[str]:
    """The adaptation runs a scale's pipeline makes (METHOD/SIZE/BUDGET), as the workflow lists them."""
    return scale_runs(config["adapt"])


def load_results(folder: str | Path, reference: str | Path, config: dict | None = None) -> Results:
    """Read every results file the tables read under `folder`, for the runs of `config` (default: the
    scale named by the folder, workflow/config/NAME.yaml). A run with any file missing or damaged is
    left out and noted, as are missing base, ceiling and hardware panels."""
    from alter.config import load_config

    folder = Path(folder)
    config = config if config is not None else load_config(folder.name)
    adapt = config["adapt"]
    results = Results(
        folder=folder,
        scale=config["scale"],
        primary_size=adapt["size"],
        ablation_budget=adapt["ablation_budget"],
        run_ids=run_ids(config),
        reference=load_reference(reference),
    )
    eval_dir = folder / "eval"
    try:
        results.base = {
            task: read_result(eval_dir / "base" / f"source_{task}.json", "panel") for task in SOURCE_TASKS
        }
    except AlterError as error:
        results.notes.append(f"base: {error}")
    for run_id in results.run_ids:
        method, size, budget = run_id.split("/")
        run_dir = eval_dir / run_id
        try:
            run = {
                "coordination": read_result(run_dir / "coordination.json", "panel"),
                "selection": read_result(run_dir / "selection.json", "selection"),
                "train": read_result(folder / "models" / run_id / "train.json", "train"),
            }
            for task in SOURCE_TASKS:
                run[task] = read_result(run_dir / f"source_{task}.json", "panel")
        except AlterError as error:
            results.notes.append(f"run {run_id}: {error}")
            continue
        results.runs[method, size, int(budget)] = run
    for name, _, _ in tables.CEILING_PANELS:
        try:
            results.ceiling[name] = read_result(eval_dir / "ceiling" / f"{name}.json", "panel")
        except AlterError as error:
            results.notes.append(f"ceiling {name}: {error}")
    try:
        results.hardware = read_result(eval_dir / "hardware" / "summary.json", "hardware")
    except AlterError as error:
        results.notes.append(f"hardware: {error}")
    return results


def summary(results: Results) -> Note:
    """What `load_results` read: runs, base, ceiling panels, hardware, and one line per note."""
    read = [
        f"{len(results.runs)} of {len(results.run_ids)} runs",
        "the base panels" if results.base is not None else "no base panels",
        f"{len(results.ceiling)} of {len(tables.CEILING_PANELS)} ceiling panels",
        "the hardware summary" if results.hardware is not None else "no hardware summary",
    ]
    lines = [f"{results.folder} (scale {results.scale}): read {', '.join(read)}"]
    lines += [f"not read: {note}" for note in results.notes]
    return Note("\n".join(lines))


def _empty(columns: list[str], note: str) -> pd.DataFrame:
    frame = pd.DataFrame(columns=columns)
    frame.attrs["note"] = note
    return frame


def _measure(cell) -> dict:
    """A table cell (Measured, or (Measured, Reported)) as successes, episodes, rate, interval, paper (%)."""
    ours, paper = cell if isinstance(cell, tuple) else (cell, None)
    return {
        "successes": ours.successes,
        "episodes": ours.trials,
        "rate": ours.rate,
        "ci95_low": ours.ci95[0],
        "ci95_high": ours.ci95[1],
        "paper": paper.value if paper is not None else math.nan,
    }


def coordination_frame(results: Results) -> pd.DataFrame:
    """Table I: coordination success per budget and method (selected checkpoint), beside the paper's %."""
    columns = ["budget", "single_demos", "method", "size", "checkpoint", *MEASURE_COLUMNS]
    table = tables.coordination_table(results.runs, results.primary_size, results.reference)
    rows = []
    for budget, single, method, step, cell in table.rows:
        rows.append({"budget": int(budget), "single_demos": int(single), "method": method,
                     "size": run_size(method, results.primary_size), "checkpoint": int(step), **_measure(cell)})  # fmt: skip
    return pd.DataFrame(rows, columns=columns) if rows else _empty(columns, "no adaptation runs read")


SUBGOAL_KEYS = [key for key, _ in tables.SUBGOALS] + ["success"]


def subgoal_frame(results: Results) -> pd.DataFrame:
    """The sub-goal table: per budget, method and sub-goal (`success`: all of them), the coordination
    episodes that reached it; `tray_error_cm`: the panel's median distance of the tray from its marker."""
    columns = ["budget", "method", "subgoal", *MEASURE_COLUMNS, "tray_error_cm"]
    try:
        table = tables.subgoal_table(results.runs, results.primary_size)
    except ValueError as error:
        return _empty(columns, str(error))
    rows = []
    for budget, method, *values, _ in table.rows:
        run = results.runs[method, run_size(method, results.primary_size), int(budget)]
        error_cm = run["coordination"]["subgoals"]["tray_error_cm"]["median"]
        for key, cell in zip(SUBGOAL_KEYS, values, strict=True):
            rows.append({"budget": int(budget), "method": method, "subgoal": key, **_measure(cell),
                         "tray_error_cm": error_cm})  # fmt: skip
    return pd.DataFrame(rows, columns=columns) if rows else _empty(columns, "no adaptation runs read")


RETENTION_TASKS = (*SOURCE_TASKS, "combined")


def retention_frame(results: Results) -> pd.DataFrame:
    """Table II: source success after adaptation per budget, method and task (`combined`: both
    panels together), the base policy as budget 0; beside the paper's %."""
    columns = ["budget", "method", "task", *MEASURE_COLUMNS]
    if results.base is None:
        return _empty(columns, "no base source panels read (eval/base)")
    table = tables.retention_table(results.runs, results.base, results.primary_size, results.reference)
    rows = []
    for budget, method, *values in table.rows:
        for task, cell in zip(RETENTION_TASKS, values, strict=True):
            rows.append({"budget": int(budget), "method": method, "task": task, **_measure(cell)})
    return pd.DataFrame(rows, columns=columns)


def head_size_frame(results: Results) -> pd.DataFrame:
    """Table III: coordination and combined source success (`metric`) per head size, ALTER and its
    matched FS, at the ablation budget; parameter counts from the runs' train.json."""
    columns = ["size", "method", "budget", "total_parameters", "trainable_parameters", "trainable_pct",
               "metric", *MEASURE_COLUMNS]  # fmt: skip
    budget = results.ablation_budget
    table = tables.head_size_table(results.runs, budget, results.reference)
    rows = []
    for size, method, _, _, coordination, source in table.rows:
        train = results.runs[method, size, budget]["train"]
        for metric, cell in (("coordination", coordination), ("source", source)):
            rows.append({"size": size, "method": method, "budget": budget,
                         "total_parameters": train["total_parameters"],
                         "trainable_parameters": train["trainable_parameters"],
                         "trainable_pct": 100.0 * train["trainable_parameters"] / train["total_parameters"],
                         "metric": metric, **_measure(cell)})  # fmt: skip
    if not rows:
        return _empty(columns, f"no ALTER or FS runs read at the ablation budget {budget}")
    return pd.DataFrame(rows, columns=columns)


def ceiling_frame(results: Results) -> pd.DataFrame:
    """The ceiling diagnostic: per panel (who drives each arm) and sub-goal (`success`: all of them),
    the episodes that reached it; no head, not in the paper."""
    columns = ["panel", "robot0", "robot1", "subgoal", *MEASURE_COLUMNS]
    try:
        table = tables.ceiling_table(results.ceiling)
    except ValueError as error:
        return _empty(columns, str(error))
    names = [name for name, _, _ in tables.CEILING_PANELS if name in results.ceiling]
    rows = []
    for name, (robot0, robot1, *values) in zip(names, table.rows, strict=True):
        for key, cell in zip(SUBGOAL_KEYS, values, strict=True):
            rows.append({"panel": name, "robot0": robot0, "robot1": robot1, "subgoal": key, **_measure(cell)})
    return (
        pd.DataFrame(rows, columns=columns)
        if rows
        else _empty(columns, "no ceiling panels read (eval/ceiling)")
    )


def hardware_frame(results: Results) -> pd.DataFrame:
    """Table IV: one row per (method, task) of the hardware trials: our successes/trials, rate and
    interval, the paper's count as text (e.g. 18/20), and whether the summary says its trials are the
    paper's transcribed (`transcribed`) rather than logged anew."""
    columns = [
        "method",
        "task",
        "successes",
        "trials",
        "rate",
        "ci95_low",
        "ci95_high",
        "paper",
        "transcribed",
    ]
    if results.hardware is None:
        return _empty(columns, "no hardware summary read (eval/hardware/summary.json)")
    rows = []
    for method, task_cells in results.hardware["summary"].items():
        for task, cell in task_cells.items():
            paper = results.reference.get(hardware_key(method, task))
            rows.append({
                "method": method,
                "task": task,
                "successes": cell["successes"],
                "trials": cell["trials"],
                "rate": cell["rate"],
                "ci95_low": cell["ci95"][0],
                "ci95_high": cell["ci95"][1],
                "paper": paper.text() if paper else None,
                "transcribed": bool(results.hardware.get("transcribed_from_paper", False)),
            })  # fmt: skip
    return pd.DataFrame(rows, columns=columns).sort_values(["task", "method"]).reset_index(drop=True)


def _panels(results: Results):
    """(run, method, size, budget, panel name, panel) of every evaluation panel read."""
    if results.base is not None:
        for task in SOURCE_TASKS:
            yield "base", BASE, None, 0, f"source_{task}", results.base[task]
    for (method, size, budget), run in results.runs.items():
        for name in ("coordination", *SOURCE_TASKS):
            panel = "coordination" if name == "coordination" else f"source_{name}"
            yield f"{method}/{size}/{budget}", method, size, budget, panel, run[name]
    for name, panel in results.ceiling.items():
        yield "ceiling", None, None, None, name, panel


OUTCOME_COLUMNS = [
    "run",
    "method",
    "size",
    "budget",
    "panel",
    "task",
    "episode",
    "seed",
    "mode",
    "success",
    "length",
]


def outcomes_frame(results: Results) -> pd.DataFrame:
    """One row per evaluated episode of every panel read (base and run source panels, coordination,
    ceiling): run, method, size, budget, panel, task, episode index, seed, mode, success, length and
    each of the episode's sub-goal values (a column per name; empty where the panel has none)."""
    rows = []
    for run, method, size, budget, panel_name, panel in _panels(results):
        for episode in panel.get("per_episode", []):
            row = {"run": run, "method": method, "size": size, "budget": budget, "panel": panel_name,
                   "task": panel.get("task"), "episode": episode.get("index"), "seed": episode.get("seed"),
                   "mode": episode.get("mode"), "success": episode["success"], "length": episode["length"]}  # fmt: skip
            row.update(episode.get("subgoals") or {})
            rows.append(row)
    if not rows:
        return _empty(OUTCOME_COLUMNS, "no panels with per-episode outcomes read")
    frame = pd.DataFrame(rows)
    frame["budget"] = frame["budget"].astype("Int64")  # empty for the ceiling panels
    subgoals = sorted(set(frame.columns) - set(OUTCOME_COLUMNS))
    return frame[OUTCOME_COLUMNS + subgoals]


def learning_curve_frame(results: Results) -> pd.DataFrame:
    """One row per (budget, method, checkpoint) of the selection panels, from
    alter.report.figures.learning_curve_data: success and interval, the CURVE_SUBGOALS rates (NaN
    where the file has no sub-goals) and whether the checkpoint was the one selected."""
    from alter.report.figures import CURVE_SUBGOALS, learning_curve_data

    keys = [key for key, *_ in CURVE_SUBGOALS]
    columns = ["budget", "method", "step", "successes", "episodes", "rate", "ci95_low", "ci95_high",
               *[f"{key}_rate" for key in keys], "chosen"]  # fmt: skip
    rows = []
    for budget, curves in learning_curve_data(results.runs, results.primary_size).items():
        for method, curve in curves:
            for at, (step, success) in enumerate(zip(curve["steps"], curve["success"], strict=True)):
                row = {"budget": budget, "method": method, "step": step, "successes": success["successes"],
                       "episodes": success["trials"], "rate": success["rate"], "ci95_low": success["ci95"][0],
                       "ci95_high": success["ci95"][1]}  # fmt: skip
                for key in keys:
                    part = curve["subgoals"][key][at]
                    row[f"{key}_rate"] = part["rate"] if part is not None else math.nan
                row["chosen"] = step == curve["chosen"]
                rows.append(row)
    return pd.DataFrame(rows, columns=columns) if rows else _empty(columns, "no selection panels read")


def cells(frame: pd.DataFrame, index: list[str], columns: str) -> pd.DataFrame:
    """A tidy frame as a wide one for reading: each cell 'rate [low, high]', with ' (paper)' where the
    paper reports a value."""
    if frame.empty:
        return frame

    def text(row) -> str:
        out = f"{row['rate']:.1f} [{row['ci95_low']:.0f}, {row['ci95_high']:.0f}]"
        paper = row.get("paper")
        if isinstance(paper, str) and paper:
            out += f" ({paper})"
        elif isinstance(paper, float) and not math.isnan(paper):
            out += f" ({paper:.1f})"
        return out

    shown = frame.assign(cell=frame.apply(text, axis=1))
    wide = shown.pivot(index=index, columns=columns, values="cell").fillna("")
    rows = shown[index].drop_duplicates()  # rows and columns in the frame's order, not sorted
    order = pd.MultiIndex.from_frame(rows) if len(index) > 1 else pd.Index(rows[index[0]])
    return wide.reindex(index=order, columns=shown[columns].unique())


def compare_frames(
    a: pd.DataFrame, b: pd.DataFrame, on: list[str], names: tuple[str, str] = ("a", "b")
) -> pd.DataFrame:
    """Two frames of the same kind (e.g. coordination_frame of two results folders) side by side on
    the key columns `on`: successes, episodes, rate and interval of each (suffixed by `names`) and
    `difference` = rate of the second minus rate of the first (NaN where a row is in one only)."""
    values = [c for c in ("successes", "episodes", "rate", "ci95_low", "ci95_high") if c in a and c in b]
    first, second = names
    merged = a[on + values].merge(b[on + values], on=on, how="outer", suffixes=(f"_{first}", f"_{second}"))
    merged["difference"] = merged[f"rate_{second}"] - merged[f"rate_{first}"]
    return merged


def show(frame: pd.DataFrame):
    """The frame, or a one-line Note saying why it is empty."""
    if frame.empty:
        return Note(f"nothing to show: {frame.attrs.get('note', 'no rows')}")
    return frame


def figure(results: Results, name: str):
    """results/SCALE/figures/NAME.png as an IPython image, or a Note when `alter figures` has not written it."""
    from IPython.display import Image

    path = results.folder / "figures" / f"{name}.png"
    if not path.exists():
        return Note(f"no {path} (written by alter figures: the rule figures)")
    return Image(filename=str(path))


def episodes_frame(path: str | Path) -> pd.DataFrame:
    """One row per stored episode: index, task, mode, seed, length, success (attributes only)."""
    from alter.data.store import demo_attributes

    rows = [
        {"demo": name, "task": attrs["task"], "mode": attrs["mode"], "seed": int(attrs["seed"]),
         "length": attrs["length"], "success": attrs["success"]}
        for name, attrs in demo_attributes(path)  # their checksums verified
    ]  # fmt: skip
    return pd.DataFrame(rows)
