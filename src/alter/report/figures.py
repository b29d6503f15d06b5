"""The paper's figures as PDF (TrueType fonts, no creation date: reruns are byte-identical) and PNG."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from alter.io import atomic_path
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
