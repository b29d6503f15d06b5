"""Bad inputs get one clear line (exit code 2), never a traceback or a half-written output."""

import pickle
import subprocess
import sys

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
    assert str(corrupt) in errors[0] and "run the stage that writes it" in errors[0]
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
    from alter.policy import load_policy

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
