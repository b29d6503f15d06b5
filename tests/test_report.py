from pathlib import Path

import pytest

from alter import hardware
from alter.errors import AlterError
from alter.report.figures import hardware_figure
from alter.report.reference import load_reference
from alter.report.tables import Measured, Table, hardware_table

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def reference():
    return load_reference(ROOT / "data/reference/paper.csv")


@pytest.fixture(scope="module")
def hardware_summary():
    trials = hardware.read_log(ROOT / "data/hardware/trials.csv")
    return {"summary": hardware.summarise(trials), "transcribed_from_paper": True}


def test_reference_holds_the_papers_numbers(reference):
    assert reference["twoarm_primary", "ALTER", 60, "coordination_success"].value == 87.0
    assert reference["hardware", "FS", 69, "lid_removal_success"].text() == "9/20"
    assert reference["head_size_params", "ALTER-L", 20, "total_params_millions"].trials is None


def test_reference_errors_name_the_file(tmp_path):
    with pytest.raises(AlterError, match="not found"):
        load_reference(tmp_path / "nope.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(AlterError, match=r"bad\.csv:1: expected the columns"):
        load_reference(bad)


def test_hardware_table_cells_and_bold(hardware_summary, reference):
    table = hardware_table(hardware_summary, reference)
    tex = table.to_tex("smoke")
    assert "Scale: smoke" in tex
    alter_row = next(line for line in tex.splitlines() if line.startswith("ALTER"))
    assert r"\textbf{18/20 [70, 97]} (18/20)" in alter_row
    fs_row = next(line for line in tex.splitlines() if line.startswith("FS"))
    assert r"\textbf" not in fs_row.split("&")[1]  # 13/20 is not the best coordination
    base_row = next(line for line in tex.splitlines() if line.startswith("Base"))
    assert r"\textbf" not in base_row  # the lone base row is a reference, not ranked
    csv_text = table.to_csv("smoke")
    assert "ALTER,18/20,69.9,97.2,18/20" in csv_text


def test_ties_are_all_bold():
    cell = Measured(5, 10, 50.0, (23.7, 76.3))
    table = Table("t", "c.", ["Method", "x"], [["A", cell], ["B", cell]])
    assert table.to_tex("smoke").count(r"\textbf") == 2


def test_figures_are_byte_identical_on_rerun(tmp_path, hardware_summary, reference):
    first = [
        p.read_bytes() for p in hardware_figure(hardware_summary, reference, tmp_path / "a" / "hw", "smoke")
    ]
    again = [
        p.read_bytes() for p in hardware_figure(hardware_summary, reference, tmp_path / "b" / "hw", "smoke")
    ]
    assert first == again
    assert first[0].startswith(b"%PDF") and b"CreationDate" not in first[0]
    assert b"/FontFile2" in first[0]  # TrueType fonts embedded


def _panel(successes, episodes):
    return {"successes": successes, "episodes": episodes}


def test_simulation_tables_from_runs(reference):
    from alter.report.tables import coordination_table, head_size_table, retention_table

    def run(coord, place, wipe, step=500, trainable=100, total=1000):
        return {"coordination": _panel(*coord), "place_return": _panel(*place), "wipe_return": _panel(*wipe),
                "selection": {"chosen": {"step": step}},
                "train": {"trainable_parameters": trainable, "total_parameters": total}}  # fmt: skip

    runs = {
        ("ALTER", "L", 20): run((7, 20), (10, 10), (9, 10)),
        ("FS", "L", 20): run((3, 20), (5, 10), (1, 10), total=1000),
        ("FT-multi", "full", 20): run((6, 20), (0, 10), (4, 10)),
    }
    base = {"place_return": _panel(10, 10), "wipe_return": _panel(9, 10)}
    tex = coordination_table(runs, "L", reference).to_tex("default")
    alter_row = next(line for line in tex.splitlines() if " ALTER " in line)
    assert r"\textbf{35.0 [" in alter_row and "(35.0)" in alter_row  # ours beside the paper's 35.0
    assert "20 & 0 & FT-multi" in tex  # FT-multi uses no replay
    retention = retention_table(runs, base, "L", reference).to_csv("default")
    assert "20,ALTER,100.0,72.2,100.0,99.0," in retention  # ours [interval] beside the paper's 99.0
    assert retention.splitlines()[3].split(",")[-4] == "95.0"  # ALTER combined: 19/20
    head = head_size_table(runs, 20, reference).to_tex("default")
    assert "Trainable (\\%)" in head and "10.0" in head
    assert "not in the paper" not in coordination_table(runs, "L", reference).caption
    runs["ALTER-enc", "L", 20] = run(
        (9, 20), (10, 10), (8, 10)
    )  # the variant: its row, marked in the caption
    coordination = coordination_table(runs, "L", reference)
    assert [row[2] for row in coordination.rows] == ["ALTER", "FS", "FT-multi", "ALTER-enc"]
    assert coordination.rows[-1][-1][1] is None  # no paper value beside it
    assert "ALTER-enc is not in the paper" in coordination.caption
    assert "ALTER-enc is not in the paper" in retention_table(runs, base, "L", reference).caption
    assert "ALTER-enc" not in head_size_table(runs, 20, reference).to_tex("default")  # the paper's ablation


def test_subgoal_table_shows_each_part_and_refuses_old_panels():
    from alter.report.tables import SUBGOALS, subgoal_table

    parts = {"episodes": 10, "tray_lifted": 9, "tray_cleared": 8, "sponge_lifted": 7, "wiped": 6,
             "sponge_home": 5, "tray_home": 1, "tray_arm_at_sponge": 2, "sponge_arm_at_bar": 3,
             "tray_error_cm": {"median": 4.25}}  # fmt: skip
    coordination = _panel(1, 10) | {"subgoals": parts}
    runs = {
        ("ALTER", "L", 20): {"coordination": coordination},
        ("FT-multi", "full", 20): {"coordination": coordination},
    }
    csv = subgoal_table(runs, "L").to_csv("default").splitlines()
    header = csv[1].split(",")
    row = dict(zip(header, next(line for line in csv if ",ALTER," in line).split(","), strict=True))
    for (key, title), expected in zip(
        SUBGOALS, ("90.0", "80.0", "70.0", "60.0", "50.0", "10.0", "20.0", "30.0"), strict=True
    ):
        assert row[title] == expected, key
    assert row["All (success)"] == "10.0" and row["Tray error (cm)"] == "4.2"
    del parts["tray_cleared"]  # a panel written before that milestone existed
    with pytest.raises(ValueError, match="rerun its eval_coord job"):
        subgoal_table(runs, "L")


def test_ceiling_table_rows_follow_the_panels_it_is_given():
    from alter.report.tables import CEILING_PANELS, ceiling_table

    parts = {"episodes": 8, "tray_lifted": 8, "tray_cleared": 8, "sponge_lifted": 6, "wiped": 4,
             "sponge_home": 3, "tray_home": 2, "tray_arm_at_sponge": 0, "sponge_arm_at_bar": 1,
             "tray_error_cm": {"median": 3.0}}  # fmt: skip
    ceiling = {
        "expert1_hidden": _panel(2, 8) | {"subgoals": parts},
        "base": _panel(0, 8) | {"subgoals": parts | {"tray_home": 0}},
    }
    csv = ceiling_table(ceiling).to_csv("default").splitlines()
    rows = [line.split(",") for line in csv[2:]]
    assert [row[:2] for row in rows] == [
        ["frozen base", "frozen base"],
        ["frozen base (partner hidden)", "scripted expert"],
    ]  # in CEILING_PANELS order, only the panels given
    header = csv[1].split(",")
    hidden = dict(zip(header, rows[1], strict=True))
    assert (
        hidden["Tray on marker"] == "25.0" and hidden["Wiped"] == "50.0" and hidden["All (success)"] == "25.0"
    )
    assert len({name for name, _, _ in CEILING_PANELS}) == len(CEILING_PANELS)
    del parts["wiped"]
    with pytest.raises(ValueError, match="rerun its eval_ceiling job"):
        ceiling_table(ceiling)


def test_collect_runs_names_missing_files(tmp_path):
    from alter.report.results import collect_runs

    with pytest.raises(AlterError, match="not found"):
        collect_runs(tmp_path, ["ALTER/L/20"])


def _write_json(path: Path, value: dict) -> None:
    from alter.io import write_json_atomic

    write_json_atomic(path, value)  # with its checksum, as the pipeline writes results


def _checkpoint(step, successes, tray_cleared=None, wiped=None, subgoal_episodes=4):
    point = {"step": step, "successes": successes, "success_rate": successes / 4, "per_episode": []}
    if tray_cleared is not None:
        point["subgoals"] = {"episodes": subgoal_episodes, "tray_lifted": subgoal_episodes,
                             "tray_cleared": tray_cleared, "wiped": wiped, "coverage": {"median": 0.1, "mean": 0.2}}  # fmt: skip
    return point


# Selection panels of 4 episodes; ALTER/L/20's checkpoints deliberately out of step order, FT-mixed's
# file written before selection recorded sub-goals, ALTER/XS/20 a head-size run (not in the curves).
CURVE_RUNS = {
    "ALTER/L/20": [_checkpoint(200, 3, 4, 1), _checkpoint(100, 1, 2, 0, subgoal_episodes=3)],
    "FS/L/20": [_checkpoint(100, 0, 0, 0), _checkpoint(200, 0, 1, 0)],
    "FT-mixed/full/20": [_checkpoint(100, 2), _checkpoint(200, 2)],
    "ALTER/L/40": [_checkpoint(100, 4, 4, 4)],
    "ALTER/XS/20": [_checkpoint(100, 1, 1, 1), _checkpoint(200, 1, 1, 1)],
}


@pytest.fixture
def curve_results(tmp_path, hardware_summary):
    """A results folder with every file `alter figures` reads, for the runs of CURVE_RUNS."""
    results = tmp_path / "results"
    for task in ("place_return", "wipe_return"):
        _write_json(results / "eval" / "base" / f"source_{task}.json", _panel(3, 4))
    for run_id, checkpoints in CURVE_RUNS.items():
        chosen = max(checkpoints, key=lambda c: (c["successes"], c["step"]))
        _write_json(results / "eval" / run_id / "selection.json",
                    {"episodes": 4, "checkpoints": checkpoints, "chosen": {"step": chosen["step"]}})  # fmt: skip
        _write_json(results / "eval" / run_id / "coordination.json", _panel(chosen["successes"], 4))
        for task in ("place_return", "wipe_return"):
            _write_json(results / "eval" / run_id / f"source_{task}.json", _panel(2, 4))
        _write_json(results / "models" / run_id / "train.json",
                    {"trainable_parameters": 10, "total_parameters": 100})  # fmt: skip
    _write_json(tmp_path / "hardware.json", hardware_summary)
    return results


def test_learning_curve_data_from_selection_files(curve_results):
    from alter.metrics import wilson_interval
    from alter.report.figures import learning_curve_data
    from alter.report.results import collect_runs

    runs, _ = collect_runs(curve_results, list(CURVE_RUNS))
    data = learning_curve_data(runs, "L")
    assert list(data) == [20, 40]
    assert [method for method, _ in data[20]] == ["ALTER", "FS", "FT-mixed"]  # no head-size run
    alter = dict(data[20])["ALTER"]
    assert alter["steps"] == [100, 200] and alter["chosen"] == 200 and alter["episodes"] == 4
    assert [s["rate"] for s in alter["success"]] == [25.0, 75.0]
    low, high = wilson_interval(1, 4)
    assert alter["success"][0]["ci95"] == pytest.approx([100 * low, 100 * high])
    # sub-goal rates over the episodes that recorded them (3 at step 100, 4 at step 200)
    assert [s["rate"] for s in alter["subgoals"]["tray_cleared"]] == pytest.approx([200 / 3, 100.0])
    assert [s["rate"] for s in alter["subgoals"]["wiped"]] == [0.0, 25.0]
    assert [s["rate"] for s in dict(data[20])["FS"]["subgoals"]["tray_cleared"]] == [0.0, 25.0]
    old = dict(data[20])["FT-mixed"]  # no sub-goals in the file: success only
    assert [s["rate"] for s in old["success"]] == [50.0, 50.0]
    assert old["subgoals"] == {"tray_cleared": [None, None], "wiped": [None, None]}
    assert dict(data[40])["ALTER"]["steps"] == [100]


def test_alter_figures_writes_the_learning_curves_byte_identical(curve_results, tmp_path):
    import argparse

    from alter.commands.report import figures

    written = []
    for out in ("a", "b"):
        args = argparse.Namespace(
            scale="smoke", hardware=str(tmp_path / "hardware.json"),
            reference=str(ROOT / "data/reference/paper.csv"), results=str(curve_results),
            runs=list(CURVE_RUNS), primary_size="L", ablation_budget=20, out=str(tmp_path / out),
        )  # fmt: skip
        assert figures(args) == 0
        written.append(
            [(tmp_path / out / f"learning_curves.{suffix}").read_bytes() for suffix in ("pdf", "png")]
        )
    assert written[0] == written[1]
    pdf, png = written[0]
    assert pdf.startswith(b"%PDF") and b"CreationDate" not in pdf and b"/FontFile2" in pdf
    assert png.startswith(b"\x89PNG")


def test_learning_curves_without_any_subgoals(tmp_path):
    from alter.report.figures import learning_curves_figure

    selection = {
        "episodes": 4,
        "chosen": {"step": 100},
        "checkpoints": [_checkpoint(100, 2), _checkpoint(50, 1)],
    }
    paths = learning_curves_figure(
        {("FT-multi", "full", 60): {"selection": selection}}, "L", tmp_path / "lc", "smoke"
    )
    assert [p.suffix for p in paths] == [".pdf", ".png"] and all(p.stat().st_size > 0 for p in paths)


def test_error_bars_are_never_negative_at_zero_or_all_successes():
    from alter.report.figures import _rate

    for successes, episodes in [(0, 48), (48, 48), (0, 16), (3, 7)]:
        rate, below, above = _rate({"successes": successes, "episodes": episodes})
        assert below >= 0.0 and above >= 0.0
        assert rate - below >= -1e-9 and rate + above <= 100.0 + 1e-9


# The report: its LaTeX source, and the text of the PDF built from it.

REPORT_SOURCE = ROOT / "paper/alter-reproduction.tex"
REPORT_TABLES = ("coordination", "subgoals", "ceiling", "retention", "head_size", "hardware")
REPORT_FIGURES = ("coordination", "learning_curves", "retention", "head_size", "hardware")
PDF_LIGATURES = {
    "\x0b": "ff",
    "\x0c": "fi",
    "\x0d": "fl",
    "\x0e": "ffi",
    "\x0f": "ffl",
}  # Computer Modern (OT1)


def _pdf_string(raw: bytes) -> str:
    r"""A PDF string operand's characters: escapes (\ooo octal, \( and the like) undone, ligatures spelt out."""
    import re

    text = re.sub(rb"\\([0-7]{1,3}|.)", lambda m: bytes([int(m[1], 8)]) if m[1].isdigit() else m[1], raw)
    return "".join(PDF_LIGATURES.get(ch, ch) for ch in text.decode("latin-1"))


def pdf_text(pdf: bytes) -> str:
    """The text that pdfTeX's compressed content streams show (Tj and TJ operands, in stream order), a
    space for each kern wider than a fifth of an em: enough to search a pdflatex report for words
    without poppler. Stream order is page order, the included figures' streams in between."""
    import re
    import zlib

    parts = []
    for stream in re.findall(rb"stream\r?\n(.*?)endstream", pdf, re.S):
        try:
            content = zlib.decompress(stream)
        except zlib.error:
            continue
        for array, single in re.findall(
            rb"\[((?:[^\]\\]|\\.)*)\]\s*TJ|\(((?:[^)\\]|\\.)*)\)\s*Tj", content, re.S
        ):
            if single:
                parts.append(_pdf_string(single))
            for text, kern in re.findall(rb"\(((?:[^)\\]|\\.)*)\)|(-?[\d.]+)", array):
                parts.append((" " if float(kern) < -200 else "") if kern else _pdf_string(text))
            parts.append(" ")
    return re.sub(r"\s+", " ", "".join(parts))


def _report_results(folder: Path) -> Path:
    """A results folder with every table and figure the report includes (placeholders: one cell, a dot)."""
    import matplotlib.pyplot as plt

    for name in REPORT_TABLES:
        path = folder / "tables" / f"{name}.tex"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\\begin{tabular}{l}\nplaceholder cell \\\\\n\\end{tabular}\n")
    (folder / "figures").mkdir(parents=True)
    figure = plt.figure(figsize=(1, 1))
    for name in REPORT_FIGURES:
        figure.savefig(folder / "figures" / f"{name}.pdf", metadata={"CreationDate": None, "ModDate": None})
    plt.close(figure)
    return folder


def test_report_source_sections_all_have_text_and_no_numbers_of_its_own():
    import re

    source = REPORT_SOURCE.read_text()
    assert "Stages join" not in source
    body = re.sub(r"(?<!\\)%.*", "", source[source.index(r"\begin{document}") :])
    for heading, after in re.findall(r"\\section\{([^}]*)\}\s*(\S[^\n]*)", body):
        assert not after.startswith(("\\begin", "\\section", "\\end")), f"section {heading!r} has no text"
    # every number in the text comes from the generated tables: none is typed in, apart from the
    # interval level and the robot's name (and the boxes' and include commands' widths)
    prose = re.sub(
        r"\\(includegraphics|resizebox)(\[[^]]*\])?(\{[^}]*\})*|\\(input|parbox)\{[^}]*\}", "", body
    )
    assert re.findall(r"\d", prose.replace(r"95\,\%", "").replace("xArm7", "")) == []


def test_report_definitions_print_no_absolute_path(tmp_path):
    from alter.report.paper import SCALE_NOTICES, display_path, report_definitions, scale_title

    inside = tmp_path / "repo" / "results" / "smoke"
    inside.mkdir(parents=True)
    assert display_path(inside, tmp_path / "repo") == "results/smoke"
    assert display_path(inside, tmp_path / "elsewhere") == "smoke"  # outside the repository: its name
    definitions = report_definitions(inside, "smoke", tmp_path / "repo")
    assert r"\def\resultsname{results/smoke}" in definitions
    assert rf"\def\scalenotice{{{SCALE_NOTICES['smoke']}}}" in definitions
    assert r"\scalenotice" not in report_definitions(inside, "paper", tmp_path / "repo")
    assert scale_title(str(tmp_path / "my_scale.yaml")) == "my_scale"
    assert r"\def\scalename{my\_scale}" in report_definitions(inside, str(tmp_path / "my_scale.yaml"))
    assert set(SCALE_NOTICES) == {"smoke", "default", "paper-tiny"}  # every scale but paper


@pytest.mark.skipif(not __import__("alter.report.paper").report.paper.tex_available(), reason="no TeX")
def test_report_pdf_names_its_scale_and_no_machine_path(tmp_path):
    from alter.report.paper import SCALE_NOTICES, build_report

    results = _report_results(tmp_path / "results" / "smoke")
    first = build_report(REPORT_SOURCE, results, "smoke", tmp_path / "a" / "report.pdf").read_bytes()
    text = pdf_text(first)
    assert "Not the paper's experiment. This report was built at the smoke scale, which" in text
    assert SCALE_NOTICES["smoke"] in text
    assert text.index("Not the paper's experiment") < text.index("What is reproduced here")  # page one
    assert "Stages join" not in text and "placeholder cell" in text
    for path in ("/work/", "/tmp/", "/home/", "/root/", str(Path.home()), str(tmp_path)):
        assert path not in text, path
        assert path.encode() not in first, path  # nor anywhere in the file (e.g. /PTEX.FileName)
    assert build_report(REPORT_SOURCE, results, "smoke", tmp_path / "b" / "report.pdf").read_bytes() == first
    paper = pdf_text(
        build_report(REPORT_SOURCE, results, "paper", tmp_path / "c" / "report.pdf").read_bytes()
    )
    assert "Not the paper's experiment" not in paper and "(scale: paper )" in paper
