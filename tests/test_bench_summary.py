"""The throughput targets read from benchmark files (alter.report.bench)."""

import pytest

from alter.errors import AlterError
from alter.io import write_json_atomic
from alter.report.bench import bench_targets, targets_markdown


def _write(folder, name, report):
    write_json_atomic(folder / name, report)  # as the bench commands write them


def test_targets_from_every_file(tmp_path):
    _write(tmp_path, "sim.json", {"tasks": {"place_wipe": {"physics_bound_fraction": 0.6}}})
    _write(tmp_path, "panel_profile_base.json", {"panel_over_env_rate": 0.8})
    _write(tmp_path, "panel_profile_alter.json", {"panel_over_env_rate": 0.5})
    _write(
        tmp_path,
        "policy.json",
        {"scales": {"default": {"alter_inference": {"L": {"chunk_ms_vs_base": 2.0}}}}},
    )
    # paired rounds: the median of the rounds' own ratios (1.2), not the ratio of the medians (0.3 / 0.2)
    rounds = {"ALTER": [0.3, 0.36, 0.12], "FT-mixed": [0.25, 0.2, 0.1]}
    _write(tmp_path, "adapt.json", {"methods": {m: {"s_per_step_rounds": r} for m, r in rounds.items()}})
    runs = {"workers=1,batch=8": {"jobs": 1}, "workers=1,batch=8,jobs=2": {"jobs": 2}}
    _write(tmp_path, "eval_scaling.json",
           {"runs": runs, "speedup": {"workers=1,batch=8": 1.0, "workers=1,batch=8,jobs=2": 2.0}})  # fmt: skip
    rows = {row.source: row for row in bench_targets(tmp_path)}
    assert len(rows) == 6
    assert rows["sim.json"].value == pytest.approx(0.6) and not rows["sim.json"].met
    assert rows["panel_profile_base.json"].value == pytest.approx(0.2) and rows["panel_profile_base.json"].met
    assert not rows["panel_profile_alter.json"].met
    assert not rows["policy.json"].met
    assert rows["adapt.json"].value == pytest.approx(1.2) and rows["adapt.json"].met
    scaling = rows["eval_scaling.json"]
    assert scaling.value == pytest.approx(2.0) and scaling.met
    table = targets_markdown(list(rows.values()))
    assert table.count("\n") == 8 and "| 1.20 | <= 1.50 | yes |" in table


def test_missing_files_leave_rows_out(tmp_path):
    assert bench_targets(tmp_path) == []
    _write(tmp_path, "panel_profile_base.json", {"panel_over_env_rate": 0.8})
    assert [row.source for row in bench_targets(tmp_path)] == ["panel_profile_base.json"]


def test_bad_files_name_themselves(tmp_path):
    (tmp_path / "sim.json").write_text("{not json")
    with pytest.raises(AlterError, match=r"sim\.json: not valid JSON"):
        bench_targets(tmp_path)
    _write(tmp_path, "sim.json", {"tasks": {}})
    with pytest.raises(AlterError, match=r"sim\.json: has no tasks\.place_wipe\.physics_bound_fraction"):
        bench_targets(tmp_path)
    (tmp_path / "sim.json").unlink()
    one_process = {"runs": {"workers=1,batch=8": {"jobs": 1}}, "speedup": {"workers=1,batch=8": 1.0}}
    _write(tmp_path, "eval_scaling.json", one_process)  # the old one-file-per-setting form
    with pytest.raises(AlterError, match=r"eval_scaling\.json: not one process against two"):
        bench_targets(tmp_path)
    (tmp_path / "eval_scaling.json").unlink()
    _write(
        tmp_path, "adapt.json", {"methods": {"ALTER": {"s_per_step": 0.3}, "FT-mixed": {"s_per_step": 0.2}}}
    )
    with pytest.raises(AlterError, match=r"adapt\.json: has no methods\.ALTER\.s_per_step_rounds"):
        bench_targets(tmp_path)


def test_readme_shows_the_committed_bench_summary():
    """README's throughput table is results/bench/summary.md as `alter bench summary` wrote it."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    begin, end = "<!-- bench-summary: begin -->\n", "<!-- bench-summary: end -->"
    shown = readme[readme.index(begin) + len(begin) : readme.index(end)]
    assert shown == (root / "results/bench/summary.md").read_text()
    assert shown == targets_markdown(bench_targets(root / "results/bench"))
