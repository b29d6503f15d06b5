"""alter.report.frames: the notebook's frames agree with the CSV tables `alter tables` writes."""

import argparse
import copy
import csv
import math
from pathlib import Path

import pytest

from alter import hardware
from alter.config import load_config
from alter.io import write_json_atomic
from alter.metrics import subgoal_summary
from alter.report import frames
from alter.report.tables import CEILING_PANELS, SUBGOALS

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "data/reference/paper.csv"
BOOLEAN_PARTS = [key for key, _ in SUBGOALS]


def _config() -> dict:
    """The smoke scale at the paper's budgets 20 and 60 (so the paper's values show), sizes XS and L."""
    config = copy.deepcopy(load_config("smoke"))
    config["adapt"].update(budgets=[20, 60], ablation_budget=20, sizes=["XS", "L"], size="L")
    return config


def _panel(successes: int, episodes: int, task: str, seed: int = 0) -> dict:
    """A panel as `alter evaluate` writes it: per-episode outcomes and sub-goals, and their totals;
    episode i reaches the k-th boolean sub-goal when i < episodes - k (fewer for each later part)."""
    per_episode = []
    for i in range(episodes):
        parts = {key: i < episodes - k - 1 for k, key in enumerate(BOOLEAN_PARTS)}
        parts |= {"tray_error_cm": 0.5 + i + seed, "coverage": i / episodes}
        per_episode.append({"index": i, "seed": 1000 * seed + i, "mode": f"mode{i % 2}", "length": 10 + i,
                            "success": i < successes, "subgoals": parts})  # fmt: skip
    return {"task": task, "successes": successes, "episodes": episodes, "per_episode": per_episode,
            "subgoals": subgoal_summary(per_episode)}  # fmt: skip


def _checkpoint(step: int, successes: int, episodes: int) -> dict:
    panel = _panel(successes, episodes, "place_wipe")
    return {"step": step, "successes": successes, "subgoals": panel["subgoals"]}


def _write_results(folder: Path, config: dict, skip: tuple[str, ...] = ()) -> None:
    """Every file `alter tables` reads for the runs of `config`, with counts that differ per run."""
    write_json_atomic(folder / "eval/base/source_place_return.json", _panel(9, 10, "place_return"))
    write_json_atomic(folder / "eval/base/source_wipe_return.json", _panel(7, 10, "wipe_return"))
    for n, run_id in enumerate(frames.run_ids(config)):
        if run_id in skip:
            continue
        run = folder / "eval" / run_id
        write_json_atomic(run / "coordination.json", _panel(n % 8, 8, "place_wipe", seed=n))
        write_json_atomic(run / "source_place_return.json", _panel((n + 3) % 6, 6, "place_return"))
        write_json_atomic(run / "source_wipe_return.json", _panel(n % 5, 6, "wipe_return"))
        checkpoints = [_checkpoint(20, n % 4, 4), _checkpoint(10, (n + 1) % 4, 4)]
        chosen = max(checkpoints, key=lambda c: (c["successes"], c["step"]))["step"]
        write_json_atomic(
            run / "selection.json", {"episodes": 4, "checkpoints": checkpoints, "chosen": {"step": chosen}}
        )
        write_json_atomic(folder / "models" / run_id / "train.json",
                          {"trainable_parameters": 1000 * (n + 1), "total_parameters": 100_000 + n})  # fmt: skip
    for n, (name, _, _) in enumerate(CEILING_PANELS):
        write_json_atomic(folder / f"eval/ceiling/{name}.json", _panel(n % 4, 4, "place_wipe"))
    trials = hardware.read_log(ROOT / "data/hardware/trials.csv")
    write_json_atomic(folder / "eval/hardware/summary.json",
                      {"summary": hardware.summarise(trials), "transcribed_from_paper": True})  # fmt: skip


def _alter_tables(folder: Path, config: dict, out: Path) -> dict[str, list[dict]]:
    """Run `alter tables` on `folder`; {table name: CSV rows as dicts}."""
    from alter.commands.report import tables

    args = argparse.Namespace(
        scale=config["scale"], hardware=str(folder / "eval/hardware/summary.json"), reference=str(REFERENCE),
        results=str(folder), runs=frames.run_ids(config), primary_size=config["adapt"]["size"],
        ablation_budget=config["adapt"]["ablation_budget"],
        ceiling=[str(folder / f"eval/ceiling/{name}.json") for name, _, _ in CEILING_PANELS], out=str(out),
    )  # fmt: skip
    assert tables(args) == 0
    return _read_tables(out)


def _read_tables(out: Path) -> dict[str, list[dict]]:
    read = {}
    for path in out.glob("*.csv"):
        lines = path.read_text().splitlines()[1:]  # the caption line first
        read[path.stem] = list(csv.DictReader(lines))
    return read


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """(Results, CSV tables) of a synthetic smoke-like folder."""
    folder = tmp_path_factory.mktemp("results") / "smoke"
    config = _config()
    _write_results(folder, config)
    tables = _alter_tables(folder, config, folder / "tables")
    return frames.load_results(folder, REFERENCE, config), tables


def _agrees(row: dict, csv_row: dict, title: str, counts: bool = False) -> None:
    """A frame row's value, interval and paper value as the CSV cell `title` shows them."""
    value = f"{row['successes']}/{row['trials']}" if counts else f"{row['rate']:.1f}"
    assert csv_row[title] == value, title
    assert csv_row[f"{title} ci95 low"] == f"{row['ci95_low']:.1f}", title
    assert csv_row[f"{title} ci95 high"] == f"{row['ci95_high']:.1f}", title
    paper = row["paper"]
    if not counts:
        paper = "" if math.isnan(paper) else f"{paper:.1f}"
    assert csv_row[f"{title} paper"] == (paper or ""), title


def _episodes(panel_successes: int, panel_episodes: int, row: dict) -> None:
    assert (row["successes"], row["episodes"]) == (panel_successes, panel_episodes)


def test_run_ids_are_the_pipelines():
    assert frames.run_ids(load_config("smoke")) == [
        "ALTER/L/2", "FS/L/2", "FT-mixed/full/2", "FT-multi/full/2", "ALTER-enc/L/2",
        "ALTER/XS/2", "FS/XS/2",  # the head-size ablation is the paper's: ALTER and FS only
    ]  # fmt: skip


def test_load_results_reads_every_file(written):
    results, _ = written
    assert results.notes == []
    assert len(results.runs) == len(results.run_ids) == 12
    assert set(results.ceiling) == {name for name, _, _ in CEILING_PANELS}
    assert "read 12 of 12 runs" in frames.summary(results)


def test_coordination_frame_matches_its_csv(written):
    results, tables = written
    frame = frames.coordination_frame(results)
    rows = tables["coordination"]
    assert len(frame) == len(rows) == 10
    for (_, row), csv_row in zip(frame.iterrows(), rows, strict=True):
        assert [str(row["budget"]), str(row["single_demos"]), row["method"], str(row["checkpoint"])] == [
            csv_row["Multi-agent demos"], csv_row["Single-arm demos"], csv_row["Method"], csv_row["Checkpoint"],
        ]  # fmt: skip
        _agrees(row, csv_row, "Coordination success")
        panel = results.runs[row["method"], row["size"], row["budget"]]["coordination"]
        _episodes(panel["successes"], panel["episodes"], row)
    assert frame.loc[(frame.method == "ALTER") & (frame.budget == 20), "paper"].item() == 35.0


def test_subgoal_frame_matches_its_csv(written):
    results, tables = written
    frame = frames.subgoal_frame(results)
    titles = dict(SUBGOALS) | {"success": "All (success)"}
    rows = {(r["Multi-agent demos"], r["Method"]): r for r in tables["subgoals"]}
    assert len(frame) == len(rows) * len(titles)
    for _, row in frame.iterrows():
        csv_row = rows[str(row["budget"]), row["method"]]
        _agrees(row, csv_row, titles[row["subgoal"]])
        assert csv_row["Tray error (cm)"] == f"{row['tray_error_cm']:.1f}"


def test_retention_frame_matches_its_csv_base_included(written):
    results, tables = written
    frame = frames.retention_frame(results)
    titles = {"place_return": "Place-return", "wipe_return": "Wipe", "combined": "Combined"}
    rows = {(r["Multi-arm demos"], r["Method"]): r for r in tables["retention"]}
    assert len(frame) == len(rows) * 3 and ("0", "Base") in rows
    for _, row in frame.iterrows():
        _agrees(row, rows[str(row["budget"]), row["method"]], titles[row["task"]])
    base = frame[frame.method == "Base"].set_index("task")
    assert (base.loc["combined", "successes"], base.loc["combined", "episodes"]) == (16, 20)  # 9/10 + 7/10
    assert base.loc["wipe_return", "paper"] == 94.0


def test_head_size_frame_matches_its_csv(written):
    results, tables = written
    frame = frames.head_size_frame(results)
    titles = {"coordination": "Coordination", "source": "Source"}
    rows = {(r["Size"], r["Method"]): r for r in tables["head_size"]}
    assert len(rows) == 4 and len(frame) == 8  # ALTER and FS at XS and L
    for _, row in frame.iterrows():
        csv_row = rows[row["size"], row["method"]]
        _agrees(row, csv_row, titles[row["metric"]])
        assert csv_row["Total params (M)"] == f"{row['total_parameters'] / 1e6:.3f}"
        assert csv_row["Trainable (%)"] == f"{row['trainable_pct']:.1f}"


def test_ceiling_frame_matches_its_csv(written):
    results, tables = written
    frame = frames.ceiling_frame(results)
    titles = dict(SUBGOALS) | {"success": "All (success)"}
    rows = tables["ceiling"]
    assert list(frame["panel"].unique()) == [name for name, _, _ in CEILING_PANELS]
    for (name, robot0, robot1), csv_row in zip(CEILING_PANELS, rows, strict=True):
        assert (csv_row["Robot 0 (tray)"], csv_row["Robot 1 (sponge)"]) == (robot0, robot1)
        for _, row in frame[frame.panel == name].iterrows():
            _agrees(row, csv_row, titles[row["subgoal"]])


def test_hardware_frame_matches_its_csv(written):
    results, tables = written
    frame = frames.hardware_frame(results)
    titles = {"coordination": "Coordination", "lid_removal": "Lid removal", "lid_replacement": "Lid replacement",
              "bird_pick_place": "Bird pick-place"}  # fmt: skip
    rows = {r["Method"]: r for r in tables["hardware"]}
    assert len(frame) == 15 and frame["transcribed"].all()  # Base has no coordination trials
    for _, row in frame.iterrows():
        _agrees(row, rows[row["method"]], titles[row["task"]], counts=True)


def test_outcomes_frame_has_one_row_per_episode(written):
    results, _ = written
    frame = frames.outcomes_frame(results)
    panels = 2 + 3 * len(results.runs) + len(results.ceiling)
    assert frame.groupby(["run", "panel"]).ngroups == panels
    coordination = results.runs["FS", "XS", 20]["coordination"]
    rows = frame[(frame.run == "FS/XS/20") & (frame.panel == "coordination")]
    assert len(rows) == coordination["episodes"] and rows["success"].sum() == coordination["successes"]
    assert list(rows["episode"]) == list(range(8)) and list(rows["length"]) == list(range(10, 18))
    for key in BOOLEAN_PARTS:  # each sub-goal flag, summing to the panel's total
        assert rows[key].sum() == coordination["subgoals"][key], key
    assert frame.loc[frame.run == "ceiling", "budget"].isna().all()
    assert set(frame.loc[frame.run == "base", "panel"]) == {"source_place_return", "source_wipe_return"}


def test_learning_curve_frame_is_learning_curve_data(written):
    from alter.report.figures import learning_curve_data

    results, _ = written
    frame = frames.learning_curve_frame(results)
    data = learning_curve_data(results.runs, results.primary_size)
    assert len(frame) == sum(len(curve["steps"]) for curves in data.values() for _, curve in curves)
    for budget, curves in data.items():
        for method, curve in curves:
            rows = frame[(frame.budget == budget) & (frame.method == method)]
            assert list(rows["step"]) == curve["steps"] == [10, 20]  # in step order
            assert list(rows["rate"]) == [s["rate"] for s in curve["success"]]
            assert list(rows["tray_cleared_rate"]) == [s["rate"] for s in curve["subgoals"]["tray_cleared"]]
            assert rows.loc[rows.chosen, "step"].tolist() == [curve["chosen"]]
    assert set(frame["method"]) == {"ALTER", "FS", "FT-mixed", "FT-multi", "ALTER-enc"}  # no head-size runs


def test_compare_frames_differences_and_rows_in_one_only(written, tmp_path):
    results, _ = written
    config = _config()
    _write_results(tmp_path / "smoke", config, skip=("FT-multi/full/60",))
    write_json_atomic(tmp_path / "smoke/eval/ALTER/L/20/coordination.json", _panel(8, 8, "place_wipe"))
    other = frames.load_results(tmp_path / "smoke", REFERENCE, config)
    assert len(other.notes) == 1 and other.notes[0].startswith("run FT-multi/full/60:")
    compared = frames.compare_frames(
        frames.coordination_frame(results), frames.coordination_frame(other), on=["budget", "method"]
    ).set_index(["budget", "method"])
    assert compared.loc[(20, "ALTER"), "difference"] == 100.0 - compared.loc[(20, "ALTER"), "rate_a"]
    assert compared.loc[(20, "FS"), "difference"] == 0.0
    assert math.isnan(compared.loc[(60, "FT-multi"), "rate_b"])  # in the first folder only
    assert math.isnan(compared.loc[(60, "FT-multi"), "difference"])


def test_missing_results_show_one_line(tmp_path):
    config = _config()
    folder = tmp_path / "smoke"
    _write_results(folder, config, skip=("ALTER/XS/20", "FS/XS/20", "ALTER/L/20", "FS/L/20"))
    for name in ("ceiling", "hardware"):
        for path in (folder / "eval" / name).iterdir():
            path.unlink()
    results = frames.load_results(folder, REFERENCE, config)
    assert len(results.notes) == 4 + len(CEILING_PANELS) + 1
    assert all("file not found" in note for note in results.notes)
    for make in (frames.head_size_frame, frames.ceiling_frame, frames.hardware_frame):
        shown = frames.show(make(results))
        assert (
            isinstance(shown, frames.Note) and "\n" not in shown and repr(shown).startswith("nothing to show")
        )
    assert not frames.coordination_frame(results).empty  # the runs at budget 60 are there
    assert isinstance(frames.figure(results, "coordination"), frames.Note)
    empty = frames.load_results(tmp_path / "nothing", REFERENCE, config)
    for make in (frames.coordination_frame, frames.subgoal_frame, frames.retention_frame,
                 frames.learning_curve_frame, frames.outcomes_frame):  # fmt: skip
        assert isinstance(frames.show(frames.cells(make(empty), ["budget"], "method")), frames.Note)


def test_old_panels_without_subgoals_are_a_note(written):
    results, _ = written
    old = copy.copy(results)
    old.runs = copy.deepcopy(results.runs)
    del old.runs["ALTER", "L", 20]["coordination"]["subgoals"]["wiped"]
    shown = frames.show(frames.subgoal_frame(old))
    assert isinstance(shown, frames.Note) and "rerun its eval_coord job" in shown


def test_cells_keep_the_frames_order_and_show_the_paper(written):
    results, _ = written
    wide = frames.cells(frames.retention_frame(results), ["budget", "method"], "task")
    assert list(wide.columns) == ["place_return", "wipe_return", "combined"]
    assert list(wide.index)[:3] == [(0, "Base"), (20, "ALTER"), (20, "FS")]
    assert wide.loc[(0, "Base"), "place_return"].endswith("(100.0)")
    hardware_cells = frames.cells(frames.hardware_frame(results), ["method"], "task")
    assert hardware_cells.loc["ALTER", "coordination"] == "90.0 [70, 97] (18/20)"


SMOKE = ROOT / "results/smoke"


@pytest.mark.skipif(
    not (SMOKE / "tables/coordination.csv").exists(), reason="no smoke results here (make smoke)"
)
def test_frames_match_the_smoke_runs_tables():
    results = frames.load_results(SMOKE, REFERENCE)
    tables = _read_tables(SMOKE / "tables")
    assert results.notes == []
    on_disk = {str(p.parent.relative_to(SMOKE / "eval")) for p in SMOKE.glob("eval/*/*/*/coordination.json")}
    assert on_disk == set(results.run_ids)  # run_ids lists the runs the pipeline made
    coordination = frames.coordination_frame(results)
    for (_, row), csv_row in zip(coordination.iterrows(), tables["coordination"], strict=True):
        _agrees(row, csv_row, "Coordination success")
    retention = frames.retention_frame(results)
    titles = {"place_return": "Place-return", "wipe_return": "Wipe", "combined": "Combined"}
    rows = {(r["Multi-arm demos"], r["Method"]): r for r in tables["retention"]}
    for _, row in retention.iterrows():
        _agrees(row, rows[str(row["budget"]), row["method"]], titles[row["task"]])
    assert len(frames.head_size_frame(results)) == 2 * len(tables["head_size"])
    assert len(frames.ceiling_frame(results)) == len(frames.SUBGOAL_KEYS) * len(tables["ceiling"])
