"""The paper's figures as PDF (TrueType fonts, no creation date: reruns are byte-identical) and PNG.

Each figure has a `build_*` function that returns the matplotlib Figure (what the tests inspect) and a
`*_figure` function that builds it and writes it with `save`. The paper's values are drawn as open
diamonds only where the paper reports the same cell (method, budget, size); the legend names them
("paper") only when at least one is drawn."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator

from alter.io import atomic_path
from alter.report.reference import hardware_key
from alter.report.results import combined_source, run_size
from alter.report.tables import HARDWARE_TASKS
from alter.study import BASE, HARDWARE_METHODS, SIZED_METHODS
from alter.study import METHOD_NAMES as METHOD_ORDER
from alter.study import SIZES as SIZE_ORDER

# the base grey; ALTER, FS, FT-mixed, FT-multi green, red, blue, purple; ALTER-enc orange
METHOD_COLOURS = dict(
    zip(
        (BASE, *METHOD_ORDER), ("#7f7f7f", "#2ca02c", "#d62728", "#1f77b4", "#9467bd", "#ff7f0e"), strict=True
    )
)
STYLE = {
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "font.size": 8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "svg.hashsalt": "alter",
}
PAPER = "paper"  # the gid of every artist that draws the paper's values, and their legend text
PAPER_MARKER = {"marker": "D", "markerfacecolor": "none", "markersize": 4, "linestyle": "none"}
DODGE = 0.12  # x shift between neighbouring methods on a budget axis whose budgets lie 1 apart
BUDGET_LABEL = "two-arm demonstrations (budget)"
LEGEND_OUTSIDE = {
    "fontsize": 6,
    "loc": "upper left",
    "bbox_to_anchor": (1.0, 1.0),
}  # right of the axes, off the data


def save(figure: Figure, out_stem: Path) -> list[Path]:
    """Write `out_stem`.pdf and .png atomically, without timestamps, and close the figure."""
    written = []
    with plt.rc_context(STYLE):  # the font type is read when the PDF is written
        for suffix, metadata in (
            (".pdf", {"CreationDate": None, "ModDate": None}),
            (".png", {"Software": None}),
        ):
            path = out_stem.with_suffix(suffix)
            with atomic_path(path) as tmp:
                figure.savefig(tmp, format=suffix[1:], metadata=metadata, dpi=200, bbox_inches="tight")
            written.append(path)
    plt.close(figure)
    return written


def paper_points(figure: Figure) -> int:
    """How many of the paper's values `figure` draws as markers (lines with the gid PAPER)."""
    return sum(
        len(line.get_xdata()) for axis in figure.axes for line in axis.get_lines() if line.get_gid() == PAPER
    )


def _paper_handle() -> Line2D:
    """The legend's proxy for the paper's markers (their colour is the method's in the plot)."""
    return Line2D([], [], color="black", **PAPER_MARKER)


def _legend(axis, extra: list[tuple], **kwargs) -> None:
    """The axis's labelled artists, once each, then `extra` (handle, text) pairs, as its legend."""
    handles, labels = axis.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    for handle, text in extra:
        unique[text] = handle
    axis.legend(list(unique.values()), list(unique), frameon=False, **kwargs)


def _rate(cell: dict) -> tuple[float, float, float]:
    from alter.metrics import success_summary

    summary = success_summary(cell["successes"], cell["episodes"])
    low, high = summary["ci95"]
    # the Wilson bounds at 0 or n successes lie on the rate up to rounding (e.g. 1e-17 above 0 % at
    # 0/48): error bars must not be negative
    return summary["rate"], max(0.0, summary["rate"] - low), max(0.0, high - summary["rate"])


def build_hardware(hardware: dict, reference: dict, scale: str) -> Figure:
    """Success per task and method with 95 % Wilson intervals; the paper's values as black diamonds. The
    title says when the trial log is the paper's table transcribed (as the shipped log is)."""
    with plt.rc_context(STYLE):
        figure, axis = plt.subplots(figsize=(6.0, 2.4))
        width = 0.8 / len(HARDWARE_METHODS)
        for m, method in enumerate(HARDWARE_METHODS):
            logged = hardware["summary"].get(method, {})
            label = method  # on the method's first bar only
            for t, (task, _) in enumerate(HARDWARE_TASKS):
                x = t + (m - (len(HARDWARE_METHODS) - 1) / 2) * width
                if task in logged:
                    cell = logged[task]
                    low, high = cell["ci95"]
                    axis.bar(x, cell["rate"], width * 0.9, color=METHOD_COLOURS[method], label=label)
                    label = None
                    axis.errorbar(x, cell["rate"], yerr=[[cell["rate"] - low], [high - cell["rate"]]],
                                  color="black", capsize=2, linewidth=0.8)  # fmt: skip
                paper = reference.get(hardware_key(method, task))
                if paper is not None:
                    axis.plot(x, 100 * paper.value / paper.trials, marker="D", color="black", markersize=3,
                              linestyle="none", gid=PAPER)  # fmt: skip
        axis.set_xticks(range(len(HARDWARE_TASKS)), [title for _, title in HARDWARE_TASKS])
        axis.set_ylabel("success (%)")
        axis.set_ylim(0, 105)
        source = "; log transcribed from the paper's table" if hardware.get("transcribed_from_paper") else ""
        axis.set_title(f"Hardware trials (xArm7{source}); scale: {scale}", fontsize=8)
        paper = Line2D([], [], marker="D", color="black", markersize=3, linestyle="none")
        _legend(axis, [(paper, PAPER)] if paper_points(figure) else [], ncol=5, fontsize=7, loc="upper center",
                bbox_to_anchor=(0.5, -0.12))  # fmt: skip
        return figure


def hardware_figure(hardware: dict, reference: dict, out_stem: Path, scale: str) -> list[Path]:
    """`build_hardware`, written to `out_stem`.pdf and .png."""
    return save(build_hardware(hardware, reference, scale), out_stem)


def _main_study(runs: dict, primary_size: str) -> dict[str, list[tuple[int, dict]]]:
    """The main study's runs per method in METHOD_ORDER, each as (budget, run) in budget order."""
    study = {}
    for method in METHOD_ORDER:
        size = run_size(method, primary_size)
        points = sorted(
            ((b, r) for (m, s, b), r in runs.items() if m == method and s == size), key=lambda p: p[0]
        )
        if points:
            study[method] = points
    return study


def _budget_axis(axis, budgets: list[int]) -> None:
    """A categorical x axis: one tick per budget, labelled with its value, one unit apart."""
    axis.set_xticks(range(len(budgets)), [str(b) for b in budgets])
    axis.set_xlim(-0.5, len(budgets) - 0.5)
    axis.set_xlabel(BUDGET_LABEL)


def _dodged(budgets: list[int], budget: int, method: str) -> float:
    """x of `method` at `budget`: the budget's tick, shifted by the method's place in METHOD_ORDER (at
    most 1.5 * DODGE from the tick, well inside the half unit to the next one)."""
    return budgets.index(budget) + (METHOD_ORDER.index(method) - (len(METHOD_ORDER) - 1) / 2) * DODGE


def _budget_panel(axis, study: dict, value, paper_key) -> bool:
    """Draw each method's `value(run)` (rate, below, above) per budget, and the paper's value where
    `paper_key(method, budget)` finds one in the reference; True when any paper value was drawn."""
    budgets = sorted({b for points in study.values() for b, _ in points})
    drew_paper = False
    for method, points in study.items():
        xs = [_dodged(budgets, b, method) for b, _ in points]
        rates = [value(r) for _, r in points]
        axis.errorbar(xs, [r[0] for r in rates], yerr=[[r[1] for r in rates], [r[2] for r in rates]],
                      color=METHOD_COLOURS[method], marker="o", markersize=3, capsize=2, label=method)  # fmt: skip
        paper = [(x, paper_key(method, b)) for x, (b, _) in zip(xs, points, strict=True)]
        paper = [(x, ref.value) for x, ref in paper if ref is not None]
        if paper:
            drew_paper = True
            axis.plot([x for x, _ in paper], [v for _, v in paper], color=METHOD_COLOURS[method], gid=PAPER,
                      **PAPER_MARKER)  # fmt: skip
    _budget_axis(axis, budgets)
    axis.set_ylim(-2, 102)
    return drew_paper


def build_coordination(runs: dict, primary_size: str, reference: dict, scale: str) -> Figure:
    """Coordination success per budget and method (95 % intervals); the paper's value as an open diamond
    where it reports that method at that budget."""
    with plt.rc_context(STYLE):
        figure, axis = plt.subplots(figsize=(3.4, 2.4))
        drew_paper = _budget_panel(
            axis, _main_study(runs, primary_size), lambda run: _rate(run["coordination"]),
            lambda method, budget: reference.get(("twoarm_primary", method, budget, "coordination_success")),
        )  # fmt: skip
        axis.set_ylabel("coordination success (%)")
        axis.set_title(f"Coordination; scale: {scale}", fontsize=7)
        _legend(axis, [(_paper_handle(), PAPER)] if drew_paper else [], **LEGEND_OUTSIDE)
        return figure


def coordination_figure(
    runs: dict, primary_size: str, reference: dict, out_stem: Path, scale: str
) -> list[Path]:
    """`build_coordination`, written to `out_stem`.pdf and .png."""
    return save(build_coordination(runs, primary_size, reference, scale), out_stem)


def build_retention(
    runs: dict, base: dict, primary_size: str, scale: str, reference: dict | None = None
) -> Figure:
    """Combined source success per budget and method (95 % intervals), our base policy as a dashed line;
    with a `reference`, the paper's base as a dotted line and its values as open diamonds where it
    reports that method at that budget."""
    reference = reference or {}
    with plt.rc_context(STYLE):
        figure, axis = plt.subplots(figsize=(3.4, 2.4))
        base_rate = _rate(combined_source(base))[0]
        axis.axhline(base_rate, color=METHOD_COLOURS[BASE], linestyle="--", linewidth=0.8, label=BASE)
        paper_base = reference.get(("source_retention", BASE, 0, "combined_source_success"))
        if paper_base is not None:
            axis.axhline(paper_base.value, color=METHOD_COLOURS[BASE], linestyle=":", linewidth=0.8,
                         label="Base, paper")  # fmt: skip
        drew_paper = _budget_panel(
            axis, _main_study(runs, primary_size),
            lambda run: _rate(combined_source(run)),
            lambda method, budget: reference.get(("source_retention", method, budget, "combined_source_success")),
        )  # fmt: skip
        axis.set_ylabel("combined source success (%)")
        axis.set_title(f"Source retention; scale: {scale}", fontsize=7)
        _legend(axis, [(_paper_handle(), PAPER)] if drew_paper else [], **LEGEND_OUTSIDE)
        return figure


def retention_figure(
    runs: dict, base: dict, primary_size: str, out_stem: Path, scale: str, reference: dict | None = None
) -> list[Path]:
    """`build_retention`, written to `out_stem`.pdf and .png."""
    return save(build_retention(runs, base, primary_size, scale, reference), out_stem)


HEAD_MARKERS = dict(  # ALTER filled, FS open and larger: where both coincide, both stay visible
    zip(
        SIZED_METHODS,
        ({"marker": "o", "markersize": 4}, {"marker": "s", "markersize": 6, "markerfacecolor": "none"}),
        strict=True,
    )
)


def _place_labels(figure: Figure, axis, labels: list[tuple[str, tuple[float, float], str]]) -> None:
    """Annotate each (text, (x, y), colour) beside its point, in order. A label that would overlap one
    placed before it moves one label height further from its point (up in the lower half of the axes,
    down in the upper half) until it overlaps none: coinciding points get a stack of labels."""
    renderer = figure.canvas.get_renderer()
    (x_low, x_high), (y_low, y_high) = axis.get_xlim(), axis.get_ylim()
    placed = []
    for text, (x, y), colour in labels:
        up = y < (y_low + y_high) / 2
        right = x < x_low + 0.8 * (x_high - x_low)
        dx, dy = (3 if right else -3), (2 if up else -2)
        note = axis.annotate(text, (x, y), xytext=(dx, dy), textcoords="offset points", fontsize=6, color=colour,
                             ha="left" if right else "right", va="bottom" if up else "top")  # fmt: skip
        box = note.get_window_extent(renderer)
        while any(box.overlaps(other) for other in placed):
            dy += (1 if up else -1) * (box.height * 72 / figure.dpi + 1)  # display pixels to points
            note.xyann = (dx, dy)
            box = note.get_window_extent(renderer)
        placed.append(box)


NEAR = 4.0  # percentage points: points of one method this close share one size label ("XS, S")


def _size_labels(points: list[tuple[str, float, float]], colour: str) -> list[tuple[str, tuple, str]]:
    """One label per group of near points (size, x, y) of one kind (a point joins every group it lies
    within NEAR of, in both coordinates, of any member): the group's sizes in SIZE_ORDER, at its
    first point."""
    groups: list[list[tuple[str, float, float]]] = []
    for point in points:
        near = [
            g for g in groups if any(abs(p[1] - point[1]) <= NEAR and abs(p[2] - point[2]) <= NEAR for p in g)
        ]
        merged = [p for g in near for p in g] + [point]
        groups = [g for g in groups if g not in near] + [merged]
    order = {size: i for i, size in enumerate(SIZE_ORDER)}
    groups = [sorted(g, key=lambda p: order[p[0]]) for g in groups]
    return [
        (", ".join(size for size, _, _ in g), g[0][1:], colour)
        for g in sorted(groups, key=lambda g: order[g[0][0]])
    ]


def build_head_size(runs: dict, budget: int, scale: str, reference: dict | None = None) -> Figure:
    """Coordination against combined source success for each head size (ALTER) and its matched FS,
    labelled with the sizes in the method's colour (near points of one method share a label); with a
    `reference`, the paper's point for each size we ran as an open diamond, labelled the same way."""
    reference = reference or {}
    with plt.rc_context(STYLE):
        figure, axis = plt.subplots(figsize=(3.4, 2.4))
        axis.set_xlim(-2, 102)
        axis.set_ylim(-2, 102)
        labels = []
        for method, marker in HEAD_MARKERS.items():
            colour, ours, paper = METHOD_COLOURS[method], [], []
            for size in SIZE_ORDER:
                run = runs.get((method, size, budget))
                if run is None:
                    continue
                ours.append((size, _rate(combined_source(run))[0],
                             _rate(run["coordination"])[0]))  # fmt: skip
                tag = f"{method}-{size}"
                source = reference.get(("head_size", tag, budget, "combined_source_success"))
                coordination = reference.get(("head_size", tag, budget, "coordination_success"))
                if source is not None and coordination is not None:
                    paper.append((size, source.value, coordination.value))
            if ours:
                axis.plot([x for _, x, _ in ours], [y for _, _, y in ours], color=colour, linestyle="none",
                          label=method, **marker)  # fmt: skip
            if paper:
                axis.plot([x for _, x, _ in paper], [y for _, _, y in paper], color=colour, gid=PAPER,
                          **PAPER_MARKER)  # fmt: skip
            labels += _size_labels(ours, colour) + _size_labels(paper, colour)
        _place_labels(figure, axis, labels)
        axis.set_xlabel("combined source success (%)")
        axis.set_ylabel("coordination success (%)")
        axis.set_title(f"Head size ({budget} two-arm demonstrations); scale: {scale}", fontsize=7)
        _legend(axis, [(_paper_handle(), PAPER)] if paper_points(figure) else [], **LEGEND_OUTSIDE)
        return figure


def head_size_figure(
    runs: dict, budget: int, out_stem: Path, scale: str, reference: dict | None = None
) -> list[Path]:
    """`build_head_size`, written to `out_stem`.pdf and .png."""
    return save(build_head_size(runs, budget, scale, reference), out_stem)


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
            checkpoints = sorted({step for _, curve in curves for step in curve["steps"]})
            if 0 < len(checkpoints) <= 6:  # the saved steps themselves, not a tick every 150 steps
                bottom.set_xticks(checkpoints)
            else:
                bottom.xaxis.set_major_locator(MaxNLocator(nbins=5, integer=True))  # whole steps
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
