"""The figures' axes, markers and legends, read from the matplotlib Figure objects that `build_*` return."""

from itertools import combinations
from pathlib import Path

import matplotlib.pyplot as plt
import pytest

from alter import hardware
from alter.report import figures as f
from alter.report.reference import load_reference
from alter.report.tables import HARDWARE_METHODS, HARDWARE_TASKS
from alter.study import METHOD_NAMES as METHOD_ORDER
from alter.study import SIZES as SIZE_ORDER
from alter.study import run_size

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def reference():
    return load_reference(ROOT / "data/reference/paper.csv")


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _panel(successes, episodes=10):
    return {"successes": successes, "episodes": episodes}


def _run(coordination, source):
    return {
        "coordination": _panel(coordination),
        "place_return": _panel(source),
        "wipe_return": _panel(source),
    }


def _main_study(budgets, primary_size="L"):
    """Every method at every budget, each with its own success counts."""
    return {
        (method, run_size(method, primary_size), budget): _run(m + b, 9 - m)
        for b, budget in enumerate(budgets)
        for m, method in enumerate(METHOD_ORDER)
    }


BASE = {"place_return": _panel(9), "wipe_return": _panel(8)}


def _legend_texts(axis_or_figure) -> list[str]:
    legend = axis_or_figure.get_legend() if hasattr(axis_or_figure, "get_legend") else None
    return [text.get_text() for text in legend.get_texts()] if legend else []


def _paper_cells(reference, table, metric, runs, primary_size="L"):
    """How many main-study runs the paper reports a `table` `metric` for (the markers a figure owes)."""
    return sum(
        (table, method, budget, metric) in reference
        for (method, size, budget) in runs
        if size == run_size(method, primary_size)
    )


@pytest.mark.parametrize("budgets", [[2], [20, 40, 60], [5, 20]])
@pytest.mark.parametrize("which", ["coordination", "retention"])
def test_budget_axes_tick_at_the_budgets_and_paper_markers_where_the_paper_has_them(
    budgets, which, reference
):
    runs = _main_study(budgets)
    if which == "coordination":
        figure = f.build_coordination(runs, "L", reference, "smoke")
        expected = _paper_cells(reference, "twoarm_primary", "coordination_success", runs)
    else:
        figure = f.build_retention(runs, BASE, "L", "smoke", reference)
        expected = _paper_cells(reference, "source_retention", "combined_source_success", runs)
    (axis,) = figure.axes
    assert [t.get_text() for t in axis.get_xticklabels()] == [str(b) for b in budgets]
    assert list(axis.get_xticks()) == list(range(len(budgets)))
    assert axis.get_xlabel() == f.BUDGET_LABEL
    # every point (ours and the paper's) sits closer to its own tick than half the way to the next
    points = [
        x
        for line in axis.get_lines()
        if line.get_marker() not in ("None", "", None)
        for x in line.get_xdata()
    ]
    assert len(points) >= 3 * len(runs)  # each run's point and its two error-bar caps
    assert all(abs(x - round(x)) < 0.25 for x in points)
    assert f.paper_points(figure) == expected
    assert expected == (0 if budgets == [2] else 4 * len({20, 40, 60} & set(budgets)))
    legend = _legend_texts(axis)
    assert ("paper" in legend) == (expected > 0)
    assert [t for t in legend if t in METHOD_ORDER] == list(METHOD_ORDER)
    assert "diamond" not in axis.get_title()
    if which == "retention":
        assert legend[:2] == ["Base", "Base, paper"]  # ours dashed, the paper's base dotted


def test_dodge_never_reaches_the_next_budget():
    spread = [f._dodged([2, 4], 2, method) for method in METHOD_ORDER]
    assert spread == sorted(spread) and max(abs(x) for x in spread) < 0.25
    assert [f._dodged([2, 4], 4, method) - 1 for method in METHOD_ORDER] == pytest.approx(spread)


def test_retention_without_a_reference_draws_only_ours():
    figure = f.build_retention(_main_study([20]), BASE, "L", "smoke")
    assert f.paper_points(figure) == 0
    assert _legend_texts(figure.axes[0]) == ["Base", *METHOD_ORDER]


def _head_runs(budget, coordinate=None):
    """ALTER and FS at every head size; `coordinate` (x, y successes of 10) puts them all on one point."""
    runs = {}
    for m, method in enumerate(("ALTER", "FS")):
        for s, size in enumerate(SIZE_ORDER):
            coordination, source = coordinate or (2 * s + m, 9 - 3 * m)
            runs[method, size, budget] = _run(coordination, source)
    return runs


def _assert_no_label_overlaps(figure):
    figure.canvas.draw()
    (axis,) = figure.axes
    boxes = [text.get_window_extent() for text in axis.texts]
    for first, second in combinations(boxes, 2):
        assert not first.overlaps(second), (first, second)
    return axis


@pytest.mark.parametrize("coordinate", [None, (0, 0)])  # spread out, and all on one point (as at smoke)
def test_head_size_labels_never_overlap_and_the_legend_names_the_methods(coordinate, reference):
    figure = f.build_head_size(_head_runs(20, coordinate), 20, "smoke", reference)
    axis = _assert_no_label_overlaps(figure)
    # every point's size named once: 8 of ours, 8 of the paper's (it reports every size at 20 demos)
    assert sorted(size for t in axis.texts for size in t.get_text().split(", ")) == sorted(SIZE_ORDER * 4)
    if coordinate:  # coinciding points of one method share one label
        assert [t.get_text() for t in axis.texts if t.xy == (0.0, 0.0)] == ["XS, S, M, L"] * 2  # ALTER, FS
    assert f.paper_points(figure) == 8
    assert _legend_texts(axis) == ["ALTER", "FS", "paper"]
    assert "circles" not in axis.get_title()


def test_head_size_at_a_budget_the_paper_lacks_draws_no_paper_markers(reference):
    runs = {key: run for key, run in _head_runs(2, (0, 0)).items() if key[1] in ("XS", "L")}
    figure = f.build_head_size(runs, 2, "smoke", reference)
    axis = _assert_no_label_overlaps(figure)
    assert [t.get_text() for t in axis.texts] == ["XS, L", "XS, L"]  # ALTER's, then FS's
    assert f.paper_points(figure) == 0
    assert _legend_texts(axis) == ["ALTER", "FS"]


def test_head_size_paper_markers_only_for_the_sizes_we_ran(reference):
    runs = {key: run for key, run in _head_runs(20).items() if key[1] == "L"}
    figure = f.build_head_size(runs, 20, "default", reference)
    assert f.paper_points(figure) == 2 and len(figure.axes[0].texts) == 4
    _assert_no_label_overlaps(figure)


def test_hardware_figure_marks_each_paper_cell_and_names_it_once(reference):
    trials = hardware.read_log(ROOT / "data/hardware/trials.csv")
    summary = {"summary": hardware.summarise(trials), "transcribed_from_paper": True}
    figure = f.build_hardware(summary, reference, "smoke")
    (axis,) = figure.axes
    expected = sum(
        ("hardware", method, 69 if method != "Base" else 0, f"{task}_success") in reference
        for method in HARDWARE_METHODS
        for task, _ in HARDWARE_TASKS
    )
    assert f.paper_points(figure) == expected > 0
    assert _legend_texts(axis) == [*HARDWARE_METHODS, "paper"]
    assert [t.get_text() for t in axis.get_xticklabels()] == [title for _, title in HARDWARE_TASKS]
    assert "transcribed from the paper" in axis.get_title()


def test_hardware_figure_without_paper_values_has_no_paper_entry():
    summary = {"summary": hardware.summarise(hardware.read_log(ROOT / "data/hardware/trials.csv"))}
    figure = f.build_hardware(summary, {}, "smoke")
    assert f.paper_points(figure) == 0 and "paper" not in _legend_texts(figure.axes[0])
    assert "transcribed" not in figure.axes[0].get_title()


def test_budget_and_head_size_figures_are_byte_identical_on_rerun(tmp_path, reference):
    runs = _main_study([20, 40]) | _head_runs(20, (0, 0))
    written = []
    for out in ("a", "b"):
        paths = f.coordination_figure(runs, "L", reference, tmp_path / out / "coordination", "smoke")
        paths += f.head_size_figure(runs, 20, tmp_path / out / "head_size", "smoke", reference)
        written.append([p.read_bytes() for p in paths])
    assert written[0] == written[1]


def test_learning_curves_tick_the_saved_checkpoints(tmp_path, monkeypatch):
    """Three checkpoints get three step ticks (not a tick every 150 steps, whose labels overlap)."""
    captured = []
    monkeypatch.setattr(f, "save", lambda figure, stem: captured.append(figure) or [])
    parts = {"episodes": 8, "tray_cleared": 4, "wiped": 3}
    selection = {
        "episodes": 8,
        "chosen": {"step": 1200},
        "checkpoints": [
            {"step": s, "successes": k, "subgoals": parts} for s, k in ((600, 1), (1200, 3), (1800, 2))
        ],
    }
    runs = {(method, run_size(method, "L"), 20): {"selection": selection} for method in ("ALTER", "FT-mixed")}
    f.learning_curves_figure(runs, "L", tmp_path / "curves", "default")
    (figure,) = captured
    bottom = figure.axes[1]
    assert list(bottom.get_xticks()) == [600, 1200, 1800]
