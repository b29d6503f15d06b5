"""Bad inputs get one clear line (exit code 2), never a traceback or a half-written output."""

import pickle
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from alter.errors import AlterError


def run_cli(*args):
    done = subprocess.run([sys.executable, "-m", "alter.cli", *args], capture_output=True, text=True)
    return done.returncode, done.stderr.strip()


def test_corrupt_demo_file_is_named_with_the_fix(tmp_path):
    corrupt = tmp_path / "demos.hdf5"
    corrupt.write_bytes(b"\x89HDF\r\n\x1a\n" + b"garbage" * 100)
    code, err = run_cli("pretrain", "--data", str(corrupt), "--scale", "smoke", "--out", str(tmp_path / "m"))
    errors = [line for line in err.splitlines() if "error:" in line]
    assert code == 2 and "Traceback" not in err and len(errors) == 1
    assert str(corrupt) in errors[0] and "rerun the stage that wrote it" in errors[0]
    assert not (tmp_path / "m" / "model.safetensors").exists()


def test_missing_demo_file(tmp_path):
    code, err = run_cli("pretrain", "--data", str(tmp_path / "absent.hdf5"), "--scale", "smoke",
                        "--out", str(tmp_path / "m"))  # fmt: skip
    assert code == 2 and "absent.hdf5" in err and "Traceback" not in err


def test_a_pickled_checkpoint_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    checkpoint = tmp_path / "policy"
    checkpoint.mkdir()
    (checkpoint / "model.safetensors").write_bytes(pickle.dumps(Payload()))
    (checkpoint / "config.json").write_text("{}")
    from alter.checkpoints import load_policy

    with pytest.raises(AlterError):
        load_policy(checkpoint)
    assert not marker.exists()


def test_a_demo_file_of_the_wrong_task_is_refused(tmp_path):
    from alter.data.store import EpisodeWriter, validate

    path = tmp_path / "place.hdf5"
    with EpisodeWriter(path, {"task": "place_return", "n_agents": 1, "obs_keys": ["state"]}):
        pass
    with pytest.raises(AlterError) as error:
        validate(path, task="place_wipe")
    assert "place_wipe" in str(error.value) and str(path) in str(error.value)


def test_an_observation_of_another_layout_is_refused_in_one_line():
    import numpy as np

    from alter.models.config import ModelConfig
    from alter.policy import DiffusionPolicy

    model = ModelConfig(state_dim=5, proprio_dim=3, d_model=16, depth=1, heads=2, ff_dim=32, horizon=4)
    policy = DiffusionPolicy(model)
    good = {"state": np.zeros(5, np.float32), "proprio": np.zeros(3, np.float32)}
    assert policy.act([good], generator=0).shape == (1, 4, 7)
    with pytest.raises(AlterError) as error:
        policy.act([dict(good, state=np.zeros(6, np.float32))], generator=0)
    assert "'state' is 6 wide" in str(error.value) and "trained on 5" in str(error.value)
    assert "\n" not in str(error.value)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("adapt.budgets=[-1]", "key adapt.budgets"),
        ("adapt.methods=[ALTERX]", "key adapt.methods"),
        ("eval.replan_every=30", "eval.replan_every = 30 is more than model.horizon = 20"),
        ("adapt.ablation_budget=7", "adapt.ablation_budget = 7 is not one of adapt.budgets"),
    ],
)
def test_config_values_out_of_range_name_key_value_and_what_is_allowed(override, message):
    from alter.config import load_config

    with pytest.raises(AlterError) as error:
        load_config("default", [override])
    assert message in str(error.value) and "\n" not in str(error.value)


def stderr_lines(stderr: str) -> list[str]:
    """stderr without robosuite's import warnings (robosuite prints them itself when imported)."""
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith("[robosuite")]


def files_under(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.mark.parametrize("where", ["under a file", "read-only folder", "folder the kernel refuses"])
def test_an_unwritable_output_path_is_one_line_before_any_work(tmp_path, where):
    import os

    if where == "under a file":
        (tmp_path / "file").write_text("")
        out = tmp_path / "file" / "sub" / "demos.hdf5"
    elif where == "read-only folder":
        if os.geteuid() == 0:
            pytest.skip("root writes into a read-only folder (see the /sys case)")
        (tmp_path / "ro").mkdir(mode=0o555)
        out = tmp_path / "ro" / "demos.hdf5"
    else:
        out = Path("/sys/alter-test/demos.hdf5")  # sysfs takes no new files, not even from root
    before = files_under(tmp_path)
    code, err = run_cli(
        "demos", "--task", "place_return", "--episodes", "1", "--seed", "0", "--out", str(out)
    )
    lines = stderr_lines(err)
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"alter demos: error: {out}: cannot write it") and "choose another" in lines[0]
    assert files_under(tmp_path) == before and not out.exists()


def test_a_bad_input_is_the_only_line_on_stderr(tmp_path):
    """No INFO line before the error: stages log when they finish, and the error ends the stage."""
    from test_sampler import write_demo_file

    demos = write_demo_file(tmp_path / "demos.hdf5")
    damaged = bytearray(demos.read_bytes())
    with h5py.File(demos) as f:
        info = f["data/demo_0/states"].id.get_chunk_info(0)
    damaged[info.byte_offset + 3] ^= 0xFF
    demos.write_bytes(bytes(damaged))
    code, err = run_cli("pretrain", "--data", str(demos), "--scale", "smoke", "--out", str(tmp_path / "m"))
    lines = stderr_lines(err)
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"alter pretrain: error: {demos}: data/demo_0/states ")
    assert "the file is damaged; delete it and rerun" in lines[0]
    assert not (tmp_path / "m").exists()


def test_an_override_error_names_the_command_line_not_the_file():
    from alter.config import load_config

    cases = {
        "adapt.bogus=1": "--override adapt.bogus=1: unknown key adapt.bogus; allowed:",
        "seed.x=1": "--override seed.x=1: seed is not a section of keys",
        "train.lr=[1": "--override train.lr=[1: the value is not valid YAML",
        "adapt.budgets=[5]": "--override adapt.budgets=[5]: adapt.ablation_budget = 2 is not one of",
        "train.steps": "--override train.steps: expected KEY=VALUE",
    }
    for override, message in cases.items():
        with pytest.raises(AlterError) as error:
            load_config("smoke", [override])
        assert str(error.value).startswith(message) and "smoke.yaml" not in str(error.value), str(error.value)


def test_an_unknown_scale_names_the_scales_there_are(tmp_path):
    code, err = run_cli("config", "--scale", "bogus")
    assert (
        code == 2
        and "unknown scale 'bogus'; allowed: smoke, default, paper, paper-tiny or a YAML file" in err
    )
    snakemake = Path(sys.executable).with_name("snakemake")
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [str(snakemake), "-n", "--config", "scale=bogus"], cwd=root, capture_output=True, text=True
    )
    assert done.returncode != 0
    assert (
        "--config scale=bogus: no workflow/config/bogus.yaml; the scales are default, paper, paper-tiny, smoke"
        in done.stdout + done.stderr
    )


def test_alter_validate_checks_each_kind_and_names_what_is_wrong(tmp_path):
    from test_sampler import write_demo_file

    from alter.cli import main
    from alter.io import write_json_atomic

    root = Path(__file__).resolve().parents[1]
    demos = write_demo_file(tmp_path / "demos.hdf5")
    model = tmp_path / "model"
    assert main(["pretrain", "--data", str(demos), "--scale", "smoke", "--override", "model.obs_keys=[state,proprio]",
                 "--steps", "2", "--threads", "1", "--out", str(model)]) == 0  # fmt: skip
    write_json_atomic(tmp_path / "panel.json", {"successes": 1, "episodes": 2, "task": "place_return"})
    files = [demos, model, model / "train_state.pt", model / "train.json", tmp_path / "panel.json",
             root / "workflow/config/smoke.yaml", root / "data/hardware/trials.csv"]  # fmt: skip
    done = subprocess.run([sys.executable, "-m", "alter.cli", "validate", *map(str, files)], capture_output=True,
                          text=True)  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = done.stdout.splitlines()
    assert len(out) == len(files) and all(
        line.startswith(f"{f}: ok, ") for line, f in zip(out, files, strict=True)
    )
    assert "episode file (place_return, 2 demos, 19 samples" in out[0] and "checkpoint (" in out[1]
    assert "resume state at step 2" in out[2] and "results JSON (panel)" in out[4]
    damaged = bytearray((model / "model.safetensors").read_bytes())
    damaged[-5] ^= 0x01
    (model / "model.safetensors").write_bytes(bytes(damaged))
    code, err = run_cli("validate", str(model))
    assert code == 2 and err.count("\n") == 0
    assert f"{model / 'model.safetensors'}: tensors or config do not match its content_sha256" in err
    code, err = run_cli("validate", str(tmp_path / "notes.txt"))
    assert code == 2 and "no such file" in err
