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
