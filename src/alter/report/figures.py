"""The paper's figures as PDF (TrueType fonts, no creation date: reruns are byte-identical) and PNG."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from alter.io import atomic_path
from alter.report.results import combined, run_size
from alter.report.tables import HARDWARE_TASKS
from alter.study import HARDWARE_METHODS
from alter.study import METHOD_NAMES as METHOD_ORDER
from alter.study import SIZES as SIZE_ORDER

METHOD_COLOURS = {
    "Base": "#7f7f7f",
    "ALTER": "#2ca02c",
    "FS": "#d62728",
    "FT-mixed": "#1f77b4",
    "FT-multi": "#9467bd",
}
STYLE = {
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "font.size": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "svg.hashsalt": "alter",
}


def save(figure, out_stem: Path) -> list[Path]:
    """Write `out_stem`.pdf and .png atomically, without timestamps."""
    written = []
    for suffix, metadata in ((".pdf", {"CreationDate": None, "ModDate": None}), (".png", {"Software": None})):
        path = out_stem.with_suffix(suffix)
        with atomic_path(path) as tmp:
            figure.savefig(tmp, format=suffix[1:], metadata=metadata, dpi=200, bbox_inches="tight")
        written.append(path)
    plt.close(figure)
    return written


def hardware_figure(hardware: dict, reference: dict, out_stem: Path, scale: str) -> list[Path]:
    """Success per task and method with 95 % Wilson intervals; the paper's values as black markers."""
    with plt.rc_context(STYLE):
        figure, axis = plt.subplots(figsize=(6.0, 2.4))
        width = 0.8 / len(HARDWARE_METHODS)
        for m, method in enumerate(HARDWARE_METHODS):
            logged = hardware["summary"].get(method, {})
            for t, (task, _) in enumerate(HARDWARE_TASKS):
                x = t + (m - (len(HARDWARE_METHODS) - 1) / 2) * width
                if task in logged:
                    cell = logged[task]
                    low, high = cell["ci95"]
                    axis.bar(x, cell["rate"], width * 0.9, color=METHOD_COLOURS[method],
                             label=method if t == 0 or not axis.get_legend_handles_labels()[1].count(method) else None)  # fmt: skip
                    axis.errorbar(x, cell["rate"], yerr=[[cell["rate"] - low], [high - cell["rate"]]],
                                  color="black", capsize=2, linewidth=0.8)  # fmt: skip
                paper = reference.get(("hardware", method, 69 if method != "Base" else 0, f"{task}_success"))
                if paper is not None:
                    axis.plot(x, 100 * paper.value / paper.trials, marker="D", color="black", markersize=3,
                              linestyle="none", label="paper" if (m, t) == (1, 0) else None)  # fmt: skip
        axis.set_xticks(range(len(HARDWARE_TASKS)), [title for _, title in HARDWARE_TASKS])
        axis.set_ylabel("success (%)")
        axis.set_ylim(0, 105)
        axis.set_title(f"Hardware trials (xArm7); scale: {scale}", fontsize=8)
        handles, labels = axis.get_legend_handles_labels()
        unique = dict(zip(labels, handles, strict=False))
        axis.legend(unique.values(), unique.keys(), ncol=5, fontsize=7, frameon=False, loc="lower center",
                    bbox_to_anchor=(0.5, -0.4))  # fmt: skip
        return save(figure, out_stem)


def _rate(cell: dict) -> tuple[float, float, float]:
    from alter.metrics import success_summary

    summary = success_summary(cell["successes"], cell["episodes"])
    low, high = summary["ci95"]
    # the Wilson bounds at 0 or n successes lie on the rate up to rounding (e.g. 1e-17 above 0 % at
    # 0/48): error bars must not be negative
    return summary["rate"], max(0.0, summary["rate"] - low), max(0.0, high - summary["rate"])


def coordination_figure(
    runs: dict, primary_size: str, reference: dict, out_stem: Path, scale: str
) -> list[Path]:
    """Coordination success vs. two-arm budget per method (95 % intervals); the paper's values as markers."""
    with plt.rc_context(STYLE):
        figure, axis = plt.subplots(figsize=(3.4, 2.4))
        for offset, method in enumerate(METHOD_ORDER):
            size = run_size(method, primary_size)
            points = sorted((b, r) for (m, s, b), r in runs.items() if m == method and s == size)
            if not points:
                continue
            budgets = [b for b, _ in points]
            rates = [_rate(r["coordination"]) for _, r in points]
            shift = [b + (offset - 1.5) * 0.6 for b in budgets]
            axis.errorbar(shift, [r[0] for r in rates], yerr=[[r[1] for r in rates], [r[2] for r in rates]],
                          color=METHOD_COLOURS[method], marker="o", markersize=3, capsize=2, label=method)  # fmt: skip
            paper = [
                (b, reference.get(("twoarm_primary", method, b, "coordination_success"))) for b in budgets
            ]
            paper = [(b, ref.value) for b, ref in paper if ref is not None]
            if paper:
                axis.plot([b for b, _ in paper], [v for _, v in paper], linestyle="none", marker="D",
                          markerfacecolor="none", color=METHOD_COLOURS[method], markersize=4)  # fmt: skip
        axis.set_xlabel("two-arm demonstrations")
        axis.set_ylabel("coordination success (%)")
        axis.set_ylim(-2, 102)
        axis.set_title(f"Coordination (open diamonds: paper); scale: {scale}", fontsize=7)
        axis.legend(fontsize=6, frameon=False)
        return save(figure, out_stem)


def retention_figure(runs: dict, base: dict, primary_size: str, out_stem: Path, scale: str) -> list[Path]:
    """Combined source success per method and budget, with the base policy as a dashed line."""
    with plt.rc_context(STYLE):
        figure, axis = plt.subplots(figsize=(3.4, 2.4))
        base_rate = _rate(combined(base["place_return"], base["wipe_return"]))[0]
        axis.axhline(base_rate, color=METHOD_COLOURS["Base"], linestyle="--", linewidth=0.8, label="Base")
        for offset, method in enumerate(METHOD_ORDER):
            size = run_size(method, primary_size)
            points = sorted((b, r) for (m, s, b), r in runs.items() if m == method and s == size)
            if points:
                rates = [_rate(combined(r["place_return"], r["wipe_return"])) for _, r in points]
                axis.errorbar([b + (offset - 1.5) * 0.6 for b, _ in points], [r[0] for r in rates],
                              yerr=[[r[1] for r in rates], [r[2] for r in rates]], color=METHOD_COLOURS[method],
                              marker="o", markersize=3, capsize=2, label=method)  # fmt: skip
        axis.set_xlabel("two-arm demonstrations")
        axis.set_ylabel("combined source success (%)")
        axis.set_ylim(-2, 102)
        axis.set_title(f"Source retention; scale: {scale}", fontsize=7)
        axis.legend(fontsize=6, frameon=False)
        return save(figure, out_stem)


def head_size_figure(runs: dict, budget: int, out_stem: Path, scale: str) -> list[Path]:
    """Coordination vs. combined source success for each head size (ALTER) and its matched FS."""
    with plt.rc_context(STYLE):
        figure, axis = plt.subplots(figsize=(3.4, 2.4))
        for method, marker in (("ALTER", "o"), ("FS", "s")):
            for size in SIZE_ORDER:
                run = runs.get((method, size, budget))
                if run is None:
                    continue
                x = _rate(combined(run["place_return"], run["wipe_return"]))[0]
                y = _rate(run["coordination"])[0]
                axis.plot(x, y, marker=marker, color=METHOD_COLOURS[method], linestyle="none")
                axis.annotate(size, (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points")
        axis.set_xlabel("combined source success (%)")
        axis.set_ylabel("coordination success (%)")
        axis.set_xlim(-2, 102)
        axis.set_ylim(-2, 102)
        axis.set_title(f"Head size ({budget} demos; circles ALTER, squares FS); {scale}", fontsize=7)
        return save(figure, out_stem)


CURVE_SUBGOALS = (
    ("tray_cleared", "tray off the dirt", "--", "s"),
    ("wiped", "dirt wiped", ":", "^"),
)  # (sub-goal key, legend text, line style, marker) of the learning curves' second row


def learning_curve_data(runs: dict, primary_size: str) -> dict[int, list[tuple[str, dict]]]:
    """Per budget, per method (the main study, as in the coordination figure), the selection panel of
    every saved checkpoint in step order: {budget: [(method, curve), ...]} with curve = {"steps",
    "episodes", "chosen" (step), "success" (success_summary per step), "subgoals" ({key: [summary or
    None per step]} for CURVE_SUBGOALS; None where a checkpoint's panel has no sub-goals, as in files
    written before selection recorded them)}."""
    from alter.metrics import success_summary
    from alter.report.results import primary_runs

    data = {}
    for budget, methods in primary_runs(runs, primary_size).items():
        curves = []
        for method, run in methods:
            selection = run["selection"]
            points = sorted(selection["checkpoints"], key=lambda c: c["step"])
            subgoals = {}
            for key, *_ in CURVE_SUBGOALS:
                values = []
                for point in points:
                    parts = point.get("subgoals") or {}
                    values.append(success_summary(parts[key], parts["episodes"]) if key in parts else None)
                subgoals[key] = values
            curves.append((method, {
                "steps": [p["step"] for p in points],
                "episodes": selection["episodes"],
                "chosen": selection["chosen"]["step"],
                "success": [success_summary(p["successes"], selection["episodes"]) for p in points],
                "subgoals": subgoals,
            }))  # fmt: skip
        data[budget] = curves
    return data


def learning_curves_figure(runs: dict, primary_size: str, out_stem: Path, scale: str) -> list[Path]:
    """Selection-panel success (95 % Wilson band) and key sub-goal rates against adaptation step, one
    column per budget; the selected checkpoint of each method as a large open circle."""
    data = learning_curve_data(runs, primary_size)
    episodes = sorted({curve["episodes"] for curves in data.values() for _, curve in curves})
    with plt.rc_context(STYLE):
        columns = max(1, len(data))
        figure, axes = plt.subplots(2, columns, figsize=(2.3 * columns + 0.4, 3.6), sharex="col",
                                    sharey="row", squeeze=False)  # fmt: skip
        for column, (budget, curves) in enumerate(data.items()):
            top, bottom = axes[0][column], axes[1][column]
            drew_subgoals = False
            for method, curve in curves:
                colour, steps = METHOD_COLOURS[method], curve["steps"]
                rates = [s["rate"] for s in curve["success"]]
                low, high = [s["ci95"][0] for s in curve["success"]], [s["ci95"][1] for s in curve["success"]]
                if len(steps) > 1:
                    top.fill_between(steps, low, high, color=colour, alpha=0.12, linewidth=0)
                else:  # a band needs two checkpoints
                    top.errorbar(steps, rates, yerr=[[rates[0] - low[0]], [high[0] - rates[0]]], color=colour,
                                 capsize=2, linewidth=0.8)  # fmt: skip
                top.plot(steps, rates, color=colour, marker="o", markersize=2.5, linewidth=1, label=method)
                if curve["chosen"] in steps:
                    at = steps.index(curve["chosen"])
                    top.plot(steps[at], rates[at], marker="o", markersize=7, markerfacecolor="none",
                             color=colour, linestyle="none")  # fmt: skip
                for key, _, style, marker in CURVE_SUBGOALS:
                    points = [(x, s["rate"]) for x, s in zip(steps, curve["subgoals"][key], strict=True) if s]
                    if points:
                        drew_subgoals = True
                        bottom.plot([x for x, _ in points], [y for _, y in points], color=colour,
                                    linestyle=style, marker=marker, markersize=2.5, linewidth=1)  # fmt: skip
            if not drew_subgoals:
                bottom.text(0.5, 0.5, "no sub-goals in these\nselection files (older alter)",
                            transform=bottom.transAxes, ha="center", va="center", fontsize=6)  # fmt: skip
            top.set_title(f"{budget} two-arm demonstrations", fontsize=7)
            bottom.set_xlabel("adaptation step")
        for axis in axes.flat:
            axis.set_ylim(-2, 102)
        axes[0][0].set_ylabel("coordination success (%)")
        axes[1][0].set_ylabel("episodes reaching\nthe sub-goal (%)")
        methods = {}
        for axis in axes[0]:
            for handle, label in zip(*axis.get_legend_handles_labels(), strict=True):
                methods.setdefault(label, handle)
        order = [m for m in METHOD_ORDER if m in methods]
        chosen = plt.Line2D([], [], color="black", marker="o", markersize=7, markerfacecolor="none",
                            linestyle="none")  # fmt: skip
        styles = [plt.Line2D([], [], color="black", linestyle=style, marker=marker, markersize=2.5, linewidth=1)
                  for _, _, style, marker in CURVE_SUBGOALS]  # fmt: skip
        figure.legend([*[methods[m] for m in order], chosen, *styles],
                      [*order, "selected checkpoint", *[text for _, text, *_ in CURVE_SUBGOALS]],
                      ncol=4, fontsize=6, frameon=False, loc="upper center", bbox_to_anchor=(0.5, 0.0))  # fmt: skip
        count = "/".join(str(n) for n in episodes) or "no"
        figure.suptitle(f"Learning curves on the selection panels ({count} episodes per checkpoint; "
                        f"bands: 95 % Wilson); scale: {scale}", fontsize=7)  # fmt: skip
        return save(figure, out_stem)
