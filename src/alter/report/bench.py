"""The throughput targets, read from the benchmark files that `make bench` writes (results/bench/).

    bench_targets(folder)   one row per target: the figure measured, the target, whether it is met
    targets_markdown(rows)  those rows as the Markdown table `alter bench summary` prints

Each target is a ratio measured within one run, so the machine's speed cancels out:

    sim.json                 two-arm env steps/s over the raw-physics bound on the same model
    panel_profile_base.json  the share of a two-arm panel's wall time spent outside the env's steps
    panel_profile_alter.json   (the policy's act calls and the rest), for the base and ALTER-L
    policy.json              ALTER-L's action-chunk latency over the base's (default scale)
    adapt.json               ALTER-L's adaptation step over FT-mixed's (the median of the rounds'
                               own ratios: the two methods take turns)
    eval_scaling.json        the wall time per panel of one evaluation process over that of two
                               processes at once (full-length two-arm panels, taking turns: its
                               speed-up of the two-process setting)

A file that is missing leaves its rows out (its command has not run).
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from alter.cost import paired_ratio
from alter.errors import AlterError
from alter.io import read_json
from alter.study import ALTER, COLLAB_TASK, FT_MIXED, PRIMARY_SIZE


@dataclass(frozen=True)
class Target:
    """One throughput target: what it measures, its value, how it compares with the bound."""

    name: str
    value: float
    bound: float
    at_least: bool  # True: value >= bound is met; False: value <= bound is met
    source: str  # the files it was read from

    @property
    def met(self) -> bool:
        return self.value >= self.bound if self.at_least else self.value <= self.bound


def _read(folder: Path, name: str) -> dict[str, Any] | None:
    """A benchmark file (checksum verified by alter.io.read_json), or None where it was not written."""
    path = folder / name
    return read_json(path, fix="rerun make bench") if path.exists() else None


def _get(report: dict[str, Any], path: str, keys: tuple[str, ...]) -> Any:
    value: Any = report
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            raise AlterError(
                f"{path}: has no {'.'.join(keys)}; it was written by another version, rerun make bench"
            )
        value = value[key]
    return value


def bench_targets(folder: str | Path = "results/bench") -> list[Target]:
    """The targets whose files exist in `folder` (see the module docstring)."""
    folder = Path(folder)
    rows: list[Target] = []
    sim = _read(folder, "sim.json")
    if sim is not None:
        value = _get(sim, "sim.json", ("tasks", COLLAB_TASK, "physics_bound_fraction"))
        rows.append(Target("two-arm env steps/s / physics bound", value, 0.75, True, "sim.json"))
    for label, name in (
        ("base", "panel_profile_base.json"),
        (f"{ALTER}-{PRIMARY_SIZE}", "panel_profile_alter.json"),
    ):
        profile = _read(folder, name)
        if profile is not None:
            outside = 1.0 - _get(profile, name, ("panel_over_env_rate",))
            rows.append(
                Target(f"{label}: share of a two-arm panel outside env steps", outside, 0.30, False, name)
            )
    policy = _read(folder, "policy.json")
    if policy is not None:
        keys = ("scales", "default", "alter_inference", PRIMARY_SIZE, "chunk_ms_vs_base")
        rows.append(Target(f"{ALTER}-{PRIMARY_SIZE} chunk latency / base's", _get(policy, "policy.json", keys),
                           1.5, False, "policy.json"))  # fmt: skip
    adapt = _read(folder, "adapt.json")
    if adapt is not None:
        alter = _get(adapt, "adapt.json", ("methods", ALTER, "s_per_step_rounds"))
        full = _get(adapt, "adapt.json", ("methods", FT_MIXED, "s_per_step_rounds"))
        if not alter or len(alter) != len(full):
            raise AlterError("adapt.json: the two methods have no paired rounds; rerun make bench")
        name = f"{ALTER}-{PRIMARY_SIZE} adaptation step / {FT_MIXED}'s"
        rows.append(Target(name, paired_ratio(alter, full), 1.5, False, "adapt.json"))
    scaling = _read(folder, "eval_scaling.json")
    if scaling is not None:
        speedup = _get(scaling, "eval_scaling.json", ("speedup",))
        two = [
            key for key, run in _get(scaling, "eval_scaling.json", ("runs",)).items() if run.get("jobs") == 2
        ]
        if len(two) != 1 or len(speedup) != 2:
            raise AlterError(
                "eval_scaling.json: not one process against two (--jobs 1 2, one setting); rerun make bench"
            )
        rows.append(Target("two evaluation processes / one (throughput)", speedup[two[0]], 1.8, True,
                           "eval_scaling.json"))  # fmt: skip
    return rows


def targets_markdown(rows: list[Target]) -> str:
    """A Markdown table: target, measured, bound, met."""
    lines = ["| target | measured | bound | met | from |", "|---|---|---|---|---|"]
    for row in rows:
        bound = (">= " if row.at_least else "<= ") + f"{row.bound:.2f}"
        lines.append(
            f"| {row.name} | {row.value:.2f} | {bound} | {'yes' if row.met else 'no'} | {row.source} |"
        )
    return "\n".join(lines) + "\n"
