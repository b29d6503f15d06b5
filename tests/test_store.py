"""HDF5 episode store, `alter demos` (nested budgets, byte-identical reruns) and `alter video`."""

import hashlib
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from alter.cli import main
from alter.data import store
from alter.errors import AlterError
from alter.experts.rollout import Episode

DOC = Path(__file__).resolve().parents[1] / "docs" / "data-format.md"


def _episode(n_agents=1, length=6, seed=3, rgb=False, task="place_return"):
    rng = np.random.default_rng(seed)
    obs = []
    for _ in range(length):
        step = []
        for _agent in range(n_agents):
            o = {
                "state": rng.normal(size=78).astype(np.float32),
                "proprio": rng.normal(size=8).astype(np.float32),
            }
            if rgb:
                o["rgb"] = rng.integers(0, 255, size=(16, 16, 3), dtype=np.uint8)
            step.append(o)
        obs.append(step)
    return Episode(
        task=task,
        mode=1,
        mode_name="forward_pad1",
        seed=seed,
        success=True,
        obs=obs,
        actions=[rng.uniform(-1, 1, size=7 * n_agents).astype(np.float32) for _ in range(length)],
        rewards=[0.0] * (length - 1) + [1.0],
        dones=[False] * (length - 1) + [True],
        states=[rng.normal(size=40) for _ in range(length)],
    )


def _meta(n_agents=1, obs_keys=("state",), task="place_return"):
    return {"task": task, "robot": "Kinova3", "n_agents": n_agents, "obs_keys": list(obs_keys), "image_size": 16,
            "control_freq": 20, "max_steps": 1800, "modes": ["a", "b"], "state_fields": [["x", 78]]}  # fmt: skip


def _sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def test_round_trip_two_agents_with_images(tmp_path):
    path = tmp_path / "collab.hdf5"
    episodes = [_episode(2, length=5, seed=s, rgb=True, task="place_wipe") for s in (1, 2)]
    with store.EpisodeWriter(path, _meta(2, ("state", "rgb"), "place_wipe"), extra={"seed": 7}) as writer:
        for ep in episodes:
            writer.add(ep)
    meta = store.validate(path, task="place_wipe")
    assert meta["n_agents"] == 2 and meta["obs_keys"] == ["state", "rgb"] and meta["seed"] == 7
    assert meta["versions"]["h5py"] == h5py.__version__
    assert store.list_demos(path) == ["demo_0", "demo_1"]
    demo = store.read_demo(path, 1)
    ep = episodes[1]
    assert demo["attrs"] == {"task": "place_wipe", "mode": "forward_pad1", "mode_index": 1, "seed": 2, "length": 5,
                             "num_samples": 5, "success": True, "n_agents": 2}  # fmt: skip
    assert np.array_equal(demo["actions"], np.array(ep.actions))
    assert demo["actions"].dtype == np.float32 and demo["actions"].shape == (5, 14)
    assert np.array_equal(demo["obs"]["agent1_state"], np.stack([s[1]["state"] for s in ep.obs]))
    assert np.array_equal(demo["obs"]["agent0_rgb"], np.stack([s[0]["rgb"] for s in ep.obs]))
    assert np.array_equal(demo["states"], np.array(ep.states)) and demo["states"].dtype == np.float64
    assert list(demo["dones"]) == [0, 0, 0, 0, 1] and demo["rewards"][-1] == 1.0
    with h5py.File(path) as f:
        ds = f["data/demo_0/obs/agent0_rgb"]
        assert ds.compression == "gzip" and ds.chunks == ds.shape
        assert f["data"].attrs["total"] == 10


def test_writer_is_atomic(tmp_path):
    path = tmp_path / "demos.hdf5"
    writer = store.EpisodeWriter(path, _meta())
    writer.add(_episode())
    assert not path.exists()
    writer.close()
    assert path.exists()
    failed = tmp_path / "failed.hdf5"
    with pytest.raises(RuntimeError), store.EpisodeWriter(failed, _meta()) as w:
        w.add(_episode())
        raise RuntimeError("expert crashed")
    assert not failed.exists() and list(tmp_path.iterdir()) == [path]


def test_same_content_same_bytes(tmp_path):
    for name in ("a.hdf5", "b.hdf5"):
        with store.EpisodeWriter(tmp_path / name, _meta()) as writer:
            writer.add(_episode())
    assert _sha(tmp_path / "a.hdf5") == _sha(tmp_path / "b.hdf5")


def test_validate_names_the_file_and_the_fix(tmp_path):
    good = tmp_path / "good.hdf5"
    with store.EpisodeWriter(good, _meta()) as writer:
        writer.add(_episode())
    with pytest.raises(AlterError, match=r"missing\.hdf5: no such episode file; create it"):
        store.validate(tmp_path / "missing.hdf5")
    truncated = tmp_path / "truncated.hdf5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(AlterError, match=r"truncated\.hdf5: .*delete it and rerun"):
        store.validate(truncated)
    garbage = tmp_path / "garbage.hdf5"
    garbage.write_bytes(b"not hdf5 at all" * 100)
    with pytest.raises(AlterError, match=r"garbage\.hdf5"):
        store.validate(garbage)
    with pytest.raises(AlterError, match=r"holds task 'place_return', expected 'wipe_return'"):
        store.validate(good, task="wipe_return")
    foreign = tmp_path / "foreign.hdf5"
    with h5py.File(foreign, "w") as f:
        f.create_group("data")
    with pytest.raises(AlterError, match=r"foreign\.hdf5: not an alter-episodes file"):
        store.validate(foreign)
    broken = tmp_path / "broken.hdf5"
    broken.write_bytes(good.read_bytes())
    with h5py.File(broken, "a") as f:
        del f["data/demo_0/states"]
    with pytest.raises(
        AlterError, match=r"broken\.hdf5: data/demo_0 \(its attributes or members\) does not match"
    ):
        store.validate(broken)
    with h5py.File(broken, "a") as f:  # checksums made to match again: the layout check still refuses it
        store._seal(f["data/demo_0"])
    with pytest.raises(AlterError, match=r"broken\.hdf5: data/demo_0: missing 'states'"):
        store.validate(broken)
    with pytest.raises(AlterError, match="no demo 3"):
        store.read_demo(good, 3)


def test_every_dataset_and_group_carries_a_checksum_that_readers_verify(tmp_path):
    path = tmp_path / "demos.hdf5"
    with store.EpisodeWriter(path, _meta(2, ("state", "rgb"), "place_wipe")) as writer:
        writer.add(_episode(2, length=5, rgb=True, task="place_wipe"))
    datasets, groups = [], []
    with h5py.File(path) as f:
        f.visititems(lambda name, item: (datasets if isinstance(item, h5py.Dataset) else groups).append(name))
        for name in datasets:
            assert f[name].fletcher32 and f[name].attrs["sha256"] == store.array_sha256(f[name][()]), name
        for name in ["/", *groups]:
            assert f[name].attrs["attrs_sha256"] == store._group_digest(f[name]), name
    assert len(datasets) == 10 and sorted(groups) == ["data", "data/demo_0", "data/demo_0/obs"]
    assert store.validate(path)["format_version"] == store.FORMAT_VERSION == 2
    # one flipped byte in the stored chunk of any dataset: one error naming the file and that dataset
    for name in datasets:
        with h5py.File(path) as f:
            info = f[name].id.get_chunk_info(0)
        damaged = bytearray(path.read_bytes())
        damaged[info.byte_offset + info.size // 2] ^= 0x10
        broken = tmp_path / "broken.hdf5"
        broken.write_bytes(bytes(damaged))
        for read in (store.validate, lambda p: list(store.iter_demos(p)), lambda p: store.read_demo(p, 0)):
            with pytest.raises(
                AlterError, match=rf"broken\.hdf5: {name} (is unreadable|does not match)"
            ) as error:
                read(broken)
            assert "\n" not in str(error.value) and "delete it and rerun" in str(error.value)
    # a changed value that HDF5's own checks cannot see (an attribute): the group's checksum does
    broken.write_bytes(path.read_bytes())
    with h5py.File(broken, "a") as f:
        f["data/demo_0"].attrs["mode"] = "backward_pad1"
    with pytest.raises(
        AlterError, match=r"data/demo_0 \(its attributes or members\) does not match its checksum"
    ):
        store.read_demo(broken, 0)
    with h5py.File(broken, "a") as f:  # and a dataset rewritten without its checksum
        f["data/demo_0"].attrs["mode"] = "forward_pad1"
        values = f["data/demo_0/states"][()]
        f["data/demo_0/states"][0, 0] = values[0, 0] + 1.0
    with pytest.raises(AlterError, match=r"data/demo_0/states does not match its checksum"):
        store.validate(broken)


def test_files_of_the_first_format_are_refused_with_the_fix(tmp_path):
    old = tmp_path / "old.hdf5"
    with h5py.File(old, "w") as f:
        f.attrs.update(
            format="alter-episodes", format_version=1, task="place_return", n_agents=1, obs_keys="[]"
        )
        f.create_group("data")
    with pytest.raises(
        AlterError, match=r"old\.hdf5: format version 1, this code reads 2; delete it and rerun"
    ):
        store.validate(old)


def test_doc_snippet_reads_a_demo(tmp_path, capsys):
    path = tmp_path / "doc.hdf5"
    with store.EpisodeWriter(path, _meta()) as writer:
        writer.add(_episode(length=4))
    snippet = re.search(r"```python\n(.*?)```", DOC.read_text(), re.S).group(1)
    exec(compile(snippet, str(DOC), "exec"), {"path": str(path)})
    assert capsys.readouterr().out.strip() == "demo_0 forward_pad1 4 (4, 7) (4, 78)"


# --- CLI ------------------------------------------------------------------------------------------
def test_demos_nested_budgets_and_identical_reruns(tmp_path, capsys):
    small, large, again = (tmp_path / n for n in ("two.hdf5", "three.hdf5", "three_again.hdf5"))
    base = ["demos", "--task", "place_return", "--seed", "5"]
    assert main([*base, "--episodes", "2", "--out", str(small)]) == 0
    assert main([*base, "--episodes", "3", "--out", str(large)]) == 0
    assert main([*base, "--episodes", "3", "--out", str(again)]) == 0
    assert "successful place_return episodes" in capsys.readouterr().out
    assert _sha(large) == _sha(again)
    meta = store.validate(large, task="place_return")
    assert meta["n_demos"] == 3 and meta["attempts"] >= 3 and meta["seed"] == 5
    modes = [store.read_demo(large, k)["attrs"]["mode"] for k in range(3)]
    assert modes == ["forward_pad0", "forward_pad1", "backward_pad0"]  # round robin
    for k in range(2):
        a, b = store.read_demo(small, k), store.read_demo(large, k)
        assert a["attrs"] == b["attrs"] and a["attrs"]["success"]
        for key in ("actions", "states", "rewards", "dones"):
            assert np.array_equal(a[key], b[key])
        assert np.array_equal(a["obs"]["agent0_state"], b["obs"]["agent0_state"])


def test_demos_rejects_bad_arguments(tmp_path, capsys):
    out = tmp_path / "x.hdf5"
    assert main(["demos", "--task", "place_return", "--episodes", "0", "--seed", "0", "--out", str(out)]) == 2
    assert main(["demos", "--task", "place_return", "--episodes", "1", "--seed", "0", "--out", str(out),
                 "--obs", "rgb"]) == 2  # fmt: skip
    assert "--obs" in capsys.readouterr().err and not out.exists()


def test_video_replays_a_stored_demo(tmp_path):
    demos = tmp_path / "wipe.hdf5"
    assert (
        main(["demos", "--task", "wipe_return", "--episodes", "1", "--seed", "1", "--out", str(demos)]) == 0
    )
    gif = tmp_path / "wipe.gif"
    assert main(["video", "--demo", str(demos), "--out", str(gif), "--size", "32", "--every", "20"]) == 0
    import imageio.v2 as imageio

    frames = imageio.mimread(gif)
    length = store.read_demo(demos, 0)["attrs"]["length"]
    assert len(frames) == len(range(0, length, 20))
    assert frames[0].shape[:2] == (32 + 18, 64)  # one shoulder view + the front view, each under a label
    band = np.asarray(frames[0])[:18, :, :3].astype(int)
    for view in (band[:, :32], band[:, 32:]):  # a dark band with light text in it, over each view
        assert np.median(view) < 40 and view.max() > 150
    assert main(["video", "--demo", str(demos), "--out", str(tmp_path / "x.avi")]) == 2


def test_video_views_are_named():
    from alter.commands.sim import labelled, view_label

    assert view_label("agent1_shoulder", 2) == "robot 1: its own camera"
    assert view_label("frontview", 1) == "front view (no policy sees it)"
    image = np.zeros((64, 96, 3), np.uint8)
    out = labelled(image, "robot 0: its own camera")
    assert out.shape == (82, 96, 3) and out.dtype == np.uint8
    assert (out[18:] == image).all() and out[:18].max() > 150


def test_data_version_follows_the_layout():
    """The demo and replay rules rerun when DATA_VERSION changes; its fingerprint must be the
    layout the code writes now (change a field of `state` and this fails with the new value)."""
    import subprocess
    import sys

    from alter.data import layout

    now = layout.layout_fingerprint()
    assert now == layout.LAYOUT_FINGERPRINT, (
        f"the data layout changed: set LAYOUT_FINGERPRINT = {now!r} in src/alter/data/layout.py"
    )
    assert f"r{layout.DATA_REVISION}-{now}" == layout.DATA_VERSION
    # the Snakefile imports it while building the DAG: it must stay free of heavy imports
    code = "import sys, alter.data.layout; print(sorted({'torch', 'robosuite', 'h5py'} & set(sys.modules)))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert loaded.stdout.strip() == "[]"
