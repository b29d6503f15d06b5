"""The paper's figures as PDF (TrueType fonts, no creation date: reruns are byte-identical) and PNG."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from alter.io import atomic_path
from alter.report.results import METHOD_ORDER, SIZE_ORDER, combined, run_size
from alter.report.tables import HARDWARE_METHODS, HARDWARE_TASKS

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
    return summary["rate"], summary["rate"] - summary["ci95"][0], summary["ci95"][1] - summary["rate"]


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
