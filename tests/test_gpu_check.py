"""`alter bench gpu-check` (alter.gpu_check) through its whole path on the CPU (`--quick`), `alter bench
loader`, and `alter bench gpu-estimate --rates`: measured training rates in place of an assumed TFLOP/s."""

import json

import pytest

from alter.cli import main
from alter.config import load_config
from alter.io import read_json, write_json_atomic
from alter.study import scale_runs


def run(argv, out) -> dict:
    assert main([*argv, "--out", str(out)]) == 0
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def quick_check(tmp_path_factory):
    """One quick gpu-check of the smoke scale on the CPU (~5 s; ~20 s where numba compiles the arm
    controller's kernels first)."""
    out = tmp_path_factory.mktemp("gpu") / "gpu.json"
    return out, run(["bench", "gpu-check", "--device", "cpu", "--scale", "smoke", "--quick"], out)


@pytest.mark.slow
def test_gpu_check_measures_training_latency_a_panel_and_memory(quick_check):
    _, report = quick_check
    assert report["device"] == "cpu" and report["gpu"] is None and report["quick"] is True
    assert set(report["train"]) == {"base", "ALTER_L", "FS_L"}
    for rate in report["train"].values():
        assert rate["batch"] == 8 and rate["steps_timed"] == 2 and rate["warmup_steps"] == 1
        assert rate["steps_per_s"] == pytest.approx(1 / rate["s_per_step"])
        assert rate["samples_per_s"] == pytest.approx(rate["batch"] * rate["steps_per_s"])
        assert rate["autocast"] is None and rate["peak_memory_bytes"] is None  # the CPU: neither
    train = report["train"]
    # ALTER trains only its head, FS a network matched to base + head
    assert train["ALTER_L"]["trainable_parameters"] < train["base"]["trainable_parameters"]
    assert train["FS_L"]["trainable_parameters"] > train["base"]["trainable_parameters"]
    sampling = load_config("smoke")["eval"]
    latency = report["latency"]
    assert latency["sampler"] == sampling["sampler"] and latency["sampler_steps"] == sampling["steps"]
    assert latency["base"]["chunk_ms"] > 0 and latency["ALTER_L"]["chunk_ms"] > 0
    panel = report["panel"]
    assert panel["task"] == "place_wipe" and panel["episodes"] == 2 and panel["max_steps"] == 20
    assert 0 < panel["env_steps"] <= 2 * 20 and panel["wall_s"] > 0
    assert report["peak_memory_bytes"] is None and report["wall_s"] > 0


@pytest.mark.slow
def test_gpu_estimate_uses_measured_rates_and_says_so(quick_check, tmp_path, capsys, monkeypatch):
    path, report = quick_check
    # a --quick file's batches are not the scale's: refused when named
    assert main(["bench", "gpu-estimate", "--scale", "smoke", "--rates", str(path), "--out", str(tmp_path / "x.json")]) == 2  # fmt: skip
    assert "a --quick check" in capsys.readouterr().err
    measured = tmp_path / "gpu.json"
    write_json_atomic(measured, read_json(path) | {"quick": False})
    estimate = run(
        ["bench", "gpu-estimate", "--scale", "smoke", "--rates", str(measured)], tmp_path / "e.json"
    )
    assert estimate["throughput"]["source"] == "measured" and estimate["assumed_tflops"] is None
    assert estimate["throughput"]["file"] == str(measured)
    rate = {key: value["samples_per_s"] for key, value in report["train"].items()}
    rate_of = {
        "base": "base",
        "ALTER": "ALTER_L",
        "FS": "FS_L",
        "FT-mixed": "base",
        "FT-multi": "base",
        "ALTER-enc": "ALTER_L",
    }
    adapt = load_config("smoke")["adapt"]
    assert set(estimate["runs"]) == {"base", *adapt["methods"]}
    for name, entry in estimate["runs"].items():
        expected = entry["jobs"] * entry["steps"] * entry["batch"] / rate[rate_of[name]] / 3600
        assert estimate["training_gpu_hours"][name] == pytest.approx(expected)
    assert sum(estimate["runs"][m]["jobs"] for m in adapt["methods"]) == len(scale_runs(adapt))
    for key, tflops in estimate["throughput"]["achieved_tflops"].items():
        assert tflops > 0, key
    # the default file, of another scale: ignored, and the report says so
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "bench").mkdir(parents=True)
    write_json_atomic(tmp_path / "results/bench/gpu.json", read_json(measured) | {"scale": "paper"})
    assumed = run(["bench", "gpu-estimate", "--scale", "smoke"], tmp_path / "a.json")
    assert assumed["throughput"]["source"] == "assumed" and assumed["assumed_tflops"] == 100.0
    assert "measured at scale 'paper', not 'smoke'" in assumed["throughput"]["note"]


def test_loader_reports_every_path_and_what_it_must_feed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["bench", "loader", "--scale", "smoke", "--batch", "16", "--batches", "3", "--threads", "1"]
    report = run(argv, tmp_path / "loader.json")
    rates = report["samples_per_s"]
    assert rates["sync"] > 0 and rates["prefetch"] > 0
    assert rates["sync_pinned"] is None and rates["prefetch_pinned"] is None and report["pinned_unavailable"]
    assert report["shapes"]["rgb"] == [16, 32, 32, 3] and report["shapes"]["actions"][0] == 16
    assert report["feeds"] is None  # no gpu-check yet
    (tmp_path / "results" / "bench").mkdir(parents=True)
    gpu = {"device": "cuda", "gpu": "a GPU", "scale": "smoke", "train": {"base": {"samples_per_s": 1000.0}}}
    write_json_atomic(tmp_path / "results/bench/gpu.json", gpu)
    fed = run(argv, tmp_path / "loader.json")["feeds"]
    assert fed["base_samples_per_s"] == 1000.0 and fed["loader_over_training"] > 0
