"""robomimic 0.3.0, the loader robosuite users have, reads `alter export robomimic` files with its defaults.

Its `SequenceDataset` (load_next_obs=True: it reads data/demo_K/next_obs) on one agent's keys, and its
env metadata helpers on `env_args` (which must carry robomimic's "type"). docs/data-format.md,
"Reading with robomimic", is the reference; its snippet is executed here.
"""

import ast
import importlib.util
import json
import os
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import robomimic
from robomimic.envs import env_base
from robomimic.utils import env_utils
from robomimic.utils.dataset import SequenceDataset
from test_sampler import write_demo_file

from alter.cli import main
from alter.data import store
from alter.data.robomimic import ROBOSUITE_ENV_TYPE

DOC = Path(__file__).resolve().parents[1] / "docs" / "data-format.md"
SEQ = 20


def robomimic_function(module: str, name: str):
    """robomimic's own function `name` of `module`, compiled from its installed source.

    robomimic.utils.file_utils imports robomimic.algo, which needs torchvision: not in the lock (the
    registry's build does not load with the CPU torch of the lab machines; requirements/overrides.txt).
    Its metadata helpers need only os, h5py and json, so the function itself runs here."""
    source = Path(importlib.util.find_spec(module).origin).read_text()
    node = next(n for n in ast.parse(source).body if isinstance(n, ast.FunctionDef) and n.name == name)
    namespace = {"os": os, "h5py": h5py, "json": json}
    exec(compile(ast.Module([node], type_ignores=[]), f"{module}.{name}", "exec"), namespace)
    return namespace[name]


@pytest.fixture(scope="module")
def scripted(tmp_path_factory):
    """One real scripted place_return episode with a 32 x 32 camera (seconds), as `alter demos` writes it,
    and its robomimic export."""
    folder = tmp_path_factory.mktemp("robomimic")
    source, out = folder / "place.hdf5", folder / "place_robomimic.hdf5"
    argv = ["demos", "--task", "place_return", "--episodes", "1", "--seed", "0", "--obs", "state,rgb",
            "--image-size", "32", "--max-steps", "200", "--out", str(source)]  # fmt: skip
    assert main(argv) == 0
    assert main(["export", "robomimic", str(source), "--out", str(out)]) == 0
    return source, out


def rows(t: int, length: int) -> np.ndarray:
    """The demo rows of robomimic's sequence starting at t: padded at the end by repeating the last row."""
    return np.minimum(np.arange(t, t + SEQ), length - 1)


def test_robomimic_is_the_release_robosuite_users_have():
    """Pinned in the lock (a test dependency), without the packages its dataset utilities never import."""
    assert robomimic.__version__ == "0.3.0"
    lock = (DOC.parents[1] / "environment.lock").read_text()
    assert "\nrobomimic==0.3.0 \\\n    --hash=sha256:" in lock
    for name in ("egl-probe", "torchvision", "tensorboard", "tensorboardx", "imageio-ffmpeg"):
        assert not re.search(rf"^{name}==", lock, re.M | re.I), name


def test_sequence_dataset_reads_an_export_with_its_defaults(scripted):
    source, out = scripted
    keys = ("agent0_state", "agent0_proprio", "agent0_rgb")
    dataset = SequenceDataset(
        hdf5_path=str(out), obs_keys=keys, dataset_keys=("actions", "rewards", "dones"), seq_length=SEQ
    )
    assert dataset.load_next_obs and dataset.hdf5_cache_mode is None  # robomimic's defaults
    demo = store.read_demo(source, 0)
    length = demo["attrs"]["length"]
    assert len(dataset) == length > SEQ
    for t in (0, length // 2, length - 5):  # the last one padded by robomimic
        item = dataset[t]
        index = rows(t, length)
        for key in keys:
            ours = demo["obs"][key]
            assert item["obs"][key].shape == (SEQ, *ours.shape[1:])
            np.testing.assert_array_equal(item["obs"][key], ours[index])
            np.testing.assert_array_equal(item["next_obs"][key], ours[np.minimum(index + 1, length - 1)])
        for key in ("actions", "rewards", "dones"):
            np.testing.assert_array_equal(item[key], demo[key][index])
    assert item["obs"]["agent0_state"].shape == (SEQ, 103) and item["actions"].shape == (SEQ, 7)
    assert item["obs"]["agent0_rgb"].shape == (SEQ, 32, 32, 3)


def test_env_metadata_is_robosuite_type(scripted):
    get_env_metadata_from_dataset = robomimic_function(
        "robomimic.utils.file_utils", "get_env_metadata_from_dataset"
    )
    env_meta = get_env_metadata_from_dataset(str(scripted[1]))
    assert env_utils.get_env_type(env_meta=env_meta) == env_base.EnvType.ROBOSUITE_TYPE == ROBOSUITE_ENV_TYPE
    assert env_utils.check_env_type(env_base.EnvType.ROBOSUITE_TYPE, env_meta=env_meta)
    assert env_meta["env_name"] == "place_return" and env_meta["env_kwargs"]["obs_keys"] == ["state", "rgb"]


def test_one_agent_of_a_two_arm_file(tmp_path):
    """Agent 1's view of a two-arm file: only its obs keys, and its 7 columns of `actions` (7:14)."""
    source = write_demo_file(
        tmp_path / "collab.hdf5", "place_wipe", 2, [("pad0_side0", 25), ("pad1_side1", 9)], 103, 8
    )
    out = tmp_path / "agent1.hdf5"
    assert main(["export", "robomimic", str(source), "--out", str(out), "--agent", "1"]) == 0
    with h5py.File(out) as f:
        assert sorted(f["data/demo_0/obs"]) == ["agent1_proprio", "agent1_state"]
    keys = ("agent1_state", "agent1_proprio")
    dataset = SequenceDataset(hdf5_path=str(out), obs_keys=keys, dataset_keys=("actions",), seq_length=SEQ)
    assert len(dataset) == 25 + 9
    for index, (demo_index, t) in {0: (0, 0), 20: (0, 20), 25: (1, 0), 33: (1, 8)}.items():
        demo, item = store.read_demo(source, demo_index), dataset[index]
        length, steps = demo["attrs"]["length"], rows(t, demo["attrs"]["length"])
        for key in keys:
            np.testing.assert_array_equal(item["obs"][key], demo["obs"][key][steps])
            np.testing.assert_array_equal(
                item["next_obs"][key], demo["obs"][key][np.minimum(steps + 1, length - 1)]
            )
        np.testing.assert_array_equal(item["actions"], demo["actions"][steps, 7:14])
        assert (item["actions"][:, :2] == [demo_index, 1]).all()  # write_demo_file: (episode, agent) in 0-1


def test_a_bad_agent_or_file_is_one_line_and_writes_nothing(tmp_path, capsys):
    source = write_demo_file(tmp_path / "place.hdf5", "place_return", 1, [("forward_pad0", 12)], 103, 8)
    out = tmp_path / "out.hdf5"
    assert main(["export", "robomimic", str(source), "--out", str(out), "--agent", "1"]) == 2
    assert "--agent 1: the file holds agents 0..0" in capsys.readouterr().err and not out.exists()
    (tmp_path / "broken.hdf5").write_bytes(b"not hdf5")
    assert main(["export", "robomimic", str(tmp_path / "broken.hdf5"), "--out", str(out)]) == 2
    assert "broken.hdf5" in capsys.readouterr().err and not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.hdf5", "place.hdf5"]  # no temporary left


def test_doc_snippet_reads_with_robomimic(scripted, capsys):
    section = DOC.read_text().split("## Reading with robomimic", 1)[1]
    snippet = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    exec(compile(snippet, str(DOC), "exec"), {"path": str(scripted[1])})
    length = store.read_demo(scripted[0], 0)["attrs"]["length"]
    assert capsys.readouterr().out.strip().endswith(f"{length} (20, 103) (20, 8) (20, 7) 1")
