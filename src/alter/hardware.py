"""Logged xArm7 hardware trials: the schema, its validation, atomic appends and the summary.

A trial log is a CSV file, one row per trial, with the columns of COLUMNS (header required):

    method     one of METHODS
    task       one of TASKS (coordination is the two-arm lid-box-bird task; the others are source tasks)
    trial      positive integer, unique per (method, task)
    success    yes or no
    duration_s seconds, optional
    timestamp  ISO 8601, optional
    operator   optional
    note       optional
    video      path of a video file, optional

Validation finds every problem, each naming the file and line; `read_log` reports them in one line
(the first, then the count and the next few), as every error of the CLI is one line.
"""

import csv
import datetime as dt
import fcntl
import io
import os
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from alter.errors import AlterError
from alter.metrics import success_summary
from alter.study import BASE, PAPER_METHODS

COLUMNS = ("method", "task", "trial", "success", "duration_s", "timestamp", "operator", "note", "video")
REQUIRED = ("method", "task", "trial", "success")
METHODS = (BASE, *PAPER_METHODS)  # what a trial log may name: the policies of the paper's methods
TASKS = ("coordination", "lid_removal", "lid_replacement", "bird_pick_place")
BOOLEAN = {"yes": True, "no": False}


@dataclass(frozen=True)
class Trial:
    method: str
    task: str
    trial: int
    success: bool
    duration_s: float | None
    timestamp: str
    operator: str
    note: str
    video: str


def _parse_row(row: dict[str, str | None], where: str) -> tuple[Trial | None, list[str]]:
    problems = []
    values = {key: (row.get(key) or "").strip() for key in COLUMNS}
    for key in REQUIRED:
        if not values[key]:
            problems.append(f"{where}: missing value for '{key}'")
    if values["method"] and values["method"] not in METHODS:
        problems.append(f"{where}: unknown method '{values['method']}'; allowed: {', '.join(METHODS)}")
    if values["task"] and values["task"] not in TASKS:
        problems.append(f"{where}: unknown task '{values['task']}'; allowed: {', '.join(TASKS)}")
    trial = None
    if values["trial"]:
        try:
            trial = int(values["trial"])
            if trial < 1:
                raise ValueError
        except ValueError:
            problems.append(f"{where}: trial '{values['trial']}' is not a positive integer")
    if values["success"] and values["success"].lower() not in BOOLEAN:
        problems.append(f"{where}: success '{values['success']}' is not yes or no")
    duration = None
    if values["duration_s"]:
        try:
            duration = float(values["duration_s"])
        except ValueError:
            problems.append(f"{where}: duration_s '{values['duration_s']}' is not a number of seconds")
    if values["timestamp"]:
        try:
            dt.datetime.fromisoformat(values["timestamp"])
        except ValueError:
            problems.append(f"{where}: timestamp '{values['timestamp']}' is not ISO 8601")
    if None in row:
        problems.append(f"{where}: more fields than the {len(COLUMNS)} columns")
    if problems:
        return None, problems
    return Trial(
        method=values["method"],
        task=values["task"],
        trial=trial,
        success=BOOLEAN[values["success"].lower()],
        duration_s=duration,
        timestamp=values["timestamp"],
        operator=values["operator"],
        note=values["note"],
        video=values["video"],
    ), []


def check_log(text: str, path: str) -> tuple[list[Trial], list[str]]:
    """Parse a trial log; return the trials and every problem found (one line each)."""
    reader = csv.DictReader(io.StringIO(text))
    header = reader.fieldnames or []
    missing = [key for key in COLUMNS if key not in header]
    if missing:
        return [], [f"{path}:1: header lacks column(s) {', '.join(missing)}; expected: {','.join(COLUMNS)}"]
    unknown = [key for key in header if key not in COLUMNS]
    if unknown:
        return [], [f"{path}:1: unknown column(s) {', '.join(unknown)}; expected: {','.join(COLUMNS)}"]
    trials, problems, seen = [], [], {}
    for row in reader:
        where = f"{path}:{reader.line_num}"
        trial, row_problems = _parse_row(row, where)
        problems += row_problems
        if trial is None:
            continue
        key = (trial.method, trial.task, trial.trial)
        if key in seen:
            problems.append(
                f"{where}: duplicate trial {trial.trial} of {trial.method} on {trial.task} (first at line {seen[key]})"
            )
            continue
        seen[key] = reader.line_num
        trials.append(trial)
    return trials, problems


def read_log(path: str | os.PathLike) -> list[Trial]:
    """Read and validate a trial log; AlterError listing every problem if it has any."""
    path = Path(path)
    if not path.exists():
        raise AlterError(f"{path}: trial log not found; create it with `alter hardware log ...`")
    try:
        trials, problems = check_log(_read_text(path), str(path))
    except csv.Error as error:
        raise AlterError(f"{path}: not a readable CSV file ({error}); fix or restore the log") from None
    if problems:
        more = f" (and {len(problems) - 1} more: {'; '.join(problems[1:4])}{'; ...' if len(problems) > 4 else ''})"
        raise AlterError(problems[0] + (more if len(problems) > 1 else ""))
    return trials


def _read_text(path: Path) -> str:
    """The log's text; AlterError naming the file when it is not a readable UTF-8 CSV."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise AlterError(f"{path}: not UTF-8 text (byte {error.start}); fix or restore the log") from None
    except OSError as error:
        raise AlterError(f"{path}: cannot read the trial log ({error.strerror})") from None
    if "\0" in text:
        line = text[: text.index("\0")].count("\n") + 1
        raise AlterError(f"{path}:{line}: a NUL byte; the log is damaged, fix or restore it")
    if text and not text.endswith("\n"):  # `alter hardware log` ends every row: the file was cut short
        raise AlterError(
            f"{path}:{text.count(chr(10)) + 1}: the last row has no line end (a truncated file?); "
            "check that row is complete, then end it with a newline"
        )
    return text


def summarise(trials: list[Trial]) -> dict:
    """Successes over trials, with Wilson intervals, per method and task."""
    counts: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    for trial in trials:
        counts[trial.method, trial.task][0] += trial.success
        counts[trial.method, trial.task][1] += 1
    summary: dict[str, dict] = {}
    for (method, task), (successes, total) in sorted(counts.items()):
        summary.setdefault(method, {})[task] = success_summary(successes, total)
    return summary


def append_trial(path: str | os.PathLike, **fields: object) -> Trial:
    """Append one validated trial under an exclusive lock (safe with concurrent writers).

    `trial` may be omitted: it becomes one more than the largest index of that method and task.
    The row goes out in a single write() and is fsync-ed before the lock is released.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+", newline="") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            handle.seek(0)
            text = handle.read()
            trials, problems = check_log(text, str(path)) if text else ([], [])
            if problems:
                raise AlterError(f"{path} is invalid, fix it before appending: {problems[0]}")
            row = {key: "" if fields.get(key) is None else str(fields[key]) for key in COLUMNS}
            if not row["trial"]:
                same = [t.trial for t in trials if t.method == row["method"] and t.task == row["task"]]
                row["trial"] = str(max(same, default=0) + 1)
            if not row["timestamp"]:
                row["timestamp"] = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
            trial, row_problems = _parse_row(row, f"{path} (new row)")
            if row_problems:
                raise AlterError(row_problems[0])
            if any((t.method, t.task, t.trial) == (trial.method, trial.task, trial.trial) for t in trials):
                raise AlterError(
                    f"{path}: trial {trial.trial} of {trial.method} on {trial.task} is already logged"
                )
            buffer = io.StringIO()
            writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
            if not text:
                writer.writeheader()
            writer.writerow(row)
            if text and not text.endswith("\n"):
                handle.write("\n")
            handle.write(buffer.getvalue())
            handle.flush()
            os.fsync(handle.fileno())
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
    return trial
