"""The paper's reported numbers (data/reference/paper.csv), looked up by table, method and metric."""

import csv
from dataclasses import dataclass
from pathlib import Path

from alter.errors import AlterError
from alter.study import BASE, HARDWARE_DEMOS

COLUMNS = ("table", "setting", "multi_demos", "single_demos", "method", "metric", "value", "unit", "trials")


@dataclass(frozen=True)
class Reported:
    value: float
    unit: str  # "percent" or "count"
    trials: int | None  # empty for parameter counts

    def text(self) -> str:
        if self.unit == "count":
            return f"{self.value:g}/{self.trials}"
        return f"{self.value:.1f}"


def hardware_key(method: str, task: str) -> tuple[str, str, int, str]:
    """The reference key of a hardware trial result: the base used no two-arm demos, the rest 69."""
    return ("hardware", method, 0 if method == BASE else HARDWARE_DEMOS, f"{task}_success")


def load_reference(path: str | Path) -> dict[tuple[str, str, int, str], Reported]:
    """Map (table, method, multi_demos, metric) -> the paper's value."""
    path = Path(path)
    if not path.exists():
        raise AlterError(f"{path}: paper reference table not found (it ships in the repository)")
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise AlterError(f"{path}:1: expected the columns {','.join(COLUMNS)}")
        reference = {}
        for row in reader:
            try:
                key = (row["table"], row["method"], int(row["multi_demos"]), row["metric"])
                reference[key] = Reported(
                    float(row["value"]), row["unit"], int(row["trials"]) if row["trials"] else None
                )
            except (TypeError, ValueError):
                raise AlterError(f"{path}:{reader.line_num}: malformed row") from None
    return reference
