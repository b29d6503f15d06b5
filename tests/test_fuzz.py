"""Seeded fuzzing of every kind of input through the CLI: each corruption is one line, exit 2, nothing written.

For each kind of input (demo file, replay file, checkpoint, resume state, scale YAML, trial log,
evaluation JSON read by the tables) a valid file is damaged in three ways, from one seed:
- flipped bytes: at random places, and inside each dataset, tensor, attribute or header on purpose;
- truncation: to random lengths, to nothing, one byte short;
- wrong types: structural edits (a dataset of another dtype or shape, a string for a count, a missing
  key) whose checksums are made to match again, so that only the readers' checks of types and shapes
  stand between them and the tables.
Each case runs the command that reads that input (in one process, as the CLI does:
tests/cli_harness.py) and must exit 2 with exactly one line on stderr that names the damaged file,
no traceback, nothing on stdout and no file written or changed.

A random flip or a truncation that leaves everything a reader sees unchanged (a flip in an unused
HDF5 index slot, in JSON whitespace; a missing last newline) may pass: the test checks that what the
file holds is then identical to the valid one. The scale YAML and the trial log are edited by
people and carry no checksum: a random flip or cut there can make another valid file, and then the
command must succeed. The flips aimed at a dataset, tensor, attribute or header and the wrong types
must be refused, always. Each test prints its counts (pytest -s).
"""

import copy
import hashlib
import json
import random
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml
from test_sampler import write_demo_file

from alter.cli import main

ROOT = Path(__file__).resolve().parents[1]
SEED = 23
RANDOM_FLIPS = 12
TRUNCATIONS = 8
RANDOM, TRUNCATED = "random flip of", "truncated"  # how a case's description starts (what may pass)


# --- the valid inputs -------------------------------------------------------------------------------
def _scale(path: Path) -> Path:
    """The smoke scale on state and proprio only (the synthetic demos have no images), 2 steps."""
    config = yaml.safe_load((ROOT / "workflow/config/smoke.yaml").read_text())
    config["model"]["obs_keys"] = ["state", "proprio"]
    config["train"].update(steps=2, checkpoint_every=1, log_every=1, batch_size=4)
    config["adapt"].update(steps=2, checkpoint_every=1, log_every=1, collab_batch=4, replay_batch=4)
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def _results_tree(root: Path) -> list[str]:
    """Every file `alter tables` reads, for the four runs it returns (checksummed, as the pipeline writes them)."""
    from alter import hardware
    from alter.io import write_json_atomic

    def panel(successes, episodes=4, task="place_wipe"):
        per_episode = [{"index": i, "success": i < successes, "length": 50, "seed": i, "mode": "m",
                        "subgoals": {"tray_lifted": True, "wiped": i < successes}} for i in range(episodes)]  # fmt: skip
        parts = {"episodes": episodes, "tray_lifted": episodes, "tray_cleared": 2, "sponge_lifted": 3,
                 "wiped": successes, "sponge_home": 1, "tray_home": 1, "tray_arm_at_sponge": 0,
                 "sponge_arm_at_bar": 1, "tray_error_cm": {"median": 3.0, "mean": 3.5}}  # fmt: skip
        return {"task": task, "successes": successes, "episodes": episodes, "per_episode": per_episode,
                "subgoals": parts, "eval": {"max_steps": 60}}  # fmt: skip

    for task in ("place_return", "wipe_return"):
        write_json_atomic(root / "eval/base" / f"source_{task}.json", panel(3, task=task))
    runs = ["ALTER/L/2", "FS/L/2", "FT-mixed/full/2", "FT-multi/full/2"]
    for k, run in enumerate(runs):
        points = [{"step": s, "successes": (k + s) % 3, "success_rate": ((k + s) % 3) / 4} for s in (1, 2)]
        chosen = max(points, key=lambda p: (p["successes"], p["step"]))
        write_json_atomic(root / "eval" / run / "selection.json",
                          {"episodes": 4, "checkpoints": points, "chosen": {"step": chosen["step"]}})  # fmt: skip
        write_json_atomic(root / "eval" / run / "coordination.json", panel(k % 4))
        for task in ("place_return", "wipe_return"):
            write_json_atomic(root / "eval" / run / f"source_{task}.json", panel(2, task=task))
        write_json_atomic(
            root / "models" / run / "train.json", {"trainable_parameters": 10 + k, "total_parameters": 100}
        )
    trials = hardware.read_log(ROOT / "data/hardware/trials.csv")
    write_json_atomic(
        root / "hardware.json", {"summary": hardware.summarise(trials), "transcribed_from_paper": True}
    )
    return runs


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Valid inputs of every kind, and a pretrained base and its run folder (2 steps, seconds)."""
    root = tmp_path_factory.mktemp("fuzz")
    scale = _scale(root / "fuzz.yaml")
    place = write_demo_file(
        root / "place.hdf5", "place_return", 1, [("forward_pad0", 12), ("forward_pad1", 9)]
    )
    wipe = write_demo_file(root / "wipe.hdf5", "wipe_return", 1, [("side0", 10), ("side1", 8)], first_id=10)
    collab = write_demo_file(root / "collab.hdf5", "place_wipe", 2, [("pad0_side0", 11), ("pad1_side1", 13)])
    replay = [write_demo_file(root / f"replay_{t}.hdf5", t, 1, [("m0", 9), ("m1", 7)], first_id=20, seed=2)
              for t in ("place_return", "wipe_return")]  # fmt: skip
    base = root / "base"
    pretrain = ["pretrain", "--data", str(place), str(wipe), "--scale", str(scale), "--threads", "1"]
    assert main([*pretrain, "--out", str(base)]) == 0
    runs = _results_tree(root / "results")
    return {"root": root, "scale": scale, "place": place, "wipe": wipe, "collab": collab, "replay": replay,
            "base": base, "pretrain": pretrain, "runs": runs}  # fmt: skip


# --- corruptions ------------------------------------------------------------------------------------
def flip(data: bytes, positions: list[int], rng: random.Random) -> bytes:
    damaged = bytearray(data)
    for position in positions:
        damaged[position] ^= rng.randrange(1, 256)
    return bytes(damaged)


FLIP_COUNTS = (1, 1, 4, 200)  # bytes flipped by the random flips, in turn


def flip_case(data: bytes, rng: random.Random, count: int) -> tuple[str, bytes]:
    positions = sorted(rng.sample(range(len(data)), min(count, len(data))))
    return f"{RANDOM} {count} byte(s) from {positions[0]}", flip(data, positions, rng)


def random_flips(data: bytes, rng: random.Random) -> list[tuple[str, bytes]]:
    return [flip_case(data, rng, FLIP_COUNTS[k % len(FLIP_COUNTS)]) for k in range(RANDOM_FLIPS)]


def truncations(data: bytes, rng: random.Random) -> list[tuple[str, bytes]]:
    lengths = [0, len(data) - 1] + [rng.randrange(1, len(data) - 1) for _ in range(TRUNCATIONS - 2)]
    return [(f"{TRUNCATED} to {n} of {len(data)} bytes", data[:n]) for n in lengths]


def ranges_flips(
    data: bytes, ranges: dict[str, tuple[int, int]], rng: random.Random
) -> list[tuple[str, bytes]]:
    """One flipped byte inside each named byte range (a dataset's chunk, a tensor, an attribute)."""
    return [
        (f"flip a byte of {name}", flip(data, [rng.randrange(lo, hi)], rng))
        for name, (lo, hi) in ranges.items()
    ]


def hdf5_ranges(path: Path) -> dict[str, tuple[int, int]]:
    """Byte ranges of every dataset chunk of demo_0 and of some attribute values of the file."""
    ranges = {}
    with h5py.File(path, "r") as f:
        demo = f["data/demo_0"]
        names = [f"obs/{k}" for k in demo["obs"]] + [k for k in demo if k != "obs"]
        for name in names:
            info = demo[name].id.get_chunk_info(0)
            ranges[f"data/demo_0/{name}"] = (info.byte_offset, info.byte_offset + info.size)
        mode = demo.attrs["mode"]
    data = path.read_bytes()
    for label, needle in (
        ("the attribute task", b"place_return"),
        ("the attribute mode", str(mode).encode()),
    ):
        at = data.find(needle)
        if at >= 0:
            ranges[label] = (at, at + len(needle))
    return ranges


def reseal_hdf5(path: Path) -> None:
    """Make every checksum of an edited episode file match again (what a careless writer would do)."""
    from alter.data import store

    with h5py.File(path, "a") as f:

        def visit(name, item):
            if isinstance(item, h5py.Dataset):
                item.attrs[store.DATASET_CHECKSUM] = store.array_sha256(item[()])

        f.visititems(visit)
        groups = [f]
        f.visititems(lambda name, item: groups.append(item) if isinstance(item, h5py.Group) else None)
        for group in groups:  # a group's checksum covers its own attributes and member names only
            store._seal(group)


def hdf5_wrong_types(path: Path, tmp: Path) -> list[tuple[str, bytes]]:
    edits = {
        "actions as int64": lambda f: _replace(f, "data/demo_0/actions", lambda a: a.astype(np.int64)),
        "actions one column short": lambda f: _replace(f, "data/demo_0/actions", lambda a: a[:, :-1]),
        "states one row short": lambda f: _replace(f, "data/demo_0/states", lambda a: a[:-1]),
        "obs state as 1-D": lambda f: _replace(f, "data/demo_0/obs/agent0_state", lambda a: a[:, 0]),
        "length as a string": lambda f: f["data/demo_0"].attrs.__setitem__("length", "twelve"),
        "success as an integer": lambda f: f["data/demo_0"].attrs.__setitem__("success", 3),
        "n_agents = 2": lambda f: f.attrs.__setitem__("n_agents", 2),
        "no rewards": lambda f: f["data/demo_0"].__delitem__("rewards"),
    }
    cases = []
    for name, edit in edits.items():
        work = tmp / "edit.hdf5"
        shutil.copyfile(path, work)
        with h5py.File(work, "a") as f:
            edit(f)
        reseal_hdf5(work)
        cases.append((f"wrong type: {name} (checksums made to match)", work.read_bytes()))
    return cases


def _replace(f: h5py.File, name: str, change) -> None:
    values = change(f[name][()])
    del f[name]
    f.create_dataset(name, data=values)


def hdf5_content(path: Path) -> dict | None:
    """Everything an episode file holds, read plainly (None if h5py cannot read it all)."""
    try:
        with h5py.File(path, "r") as f:
            content = {"/": {k: repr(v) for k, v in f.attrs.items()}}
            f.visititems(lambda name, item: content.__setitem__(name, (
                {k: repr(v) for k, v in item.attrs.items()},
                hashlib.sha256(item[()].tobytes()).hexdigest() if isinstance(item, h5py.Dataset) else None,
            )))  # fmt: skip
            return content
    except Exception:  # the point: whatever h5py makes of the damaged file
        return None


# --- running and judging ----------------------------------------------------------------------------
def snapshot(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
            for p in sorted(folder.rglob("*"))}  # fmt: skip


def run_cases(cases: list[dict]) -> dict[str, dict]:
    """Run the cases through tests/cli_harness.py (one process); {id: result}."""
    done = subprocess.run(
        [sys.executable, str(ROOT / "tests/cli_harness.py")],
        input="".join(json.dumps(case) + "\n" for case in cases), capture_output=True, text=True,
    )  # fmt: skip
    results = {r["id"]: r for r in map(json.loads, done.stdout.splitlines())}
    missing = [case["id"] for case in cases if case["id"] not in results]
    assert not missing, f"the harness died at case {missing[0]}: {done.stderr[-2000:]}"
    return results


def error_lines(stderr: str) -> list[str]:
    """stderr without robosuite's import warnings (printed by robosuite itself when it is imported)."""
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith("[robosuite")]


def fuzz(world, kind: str, make_cases, prepare, same_content=None) -> dict[str, int]:
    """Run every corruption of one kind and judge it; returns {cases, refused, accepted}.

    make_cases(rng, scratch) -> [(what, relpath, damaged bytes)]; prepare(folder) -> argv, for a fresh
    case folder, into which the damaged bytes are then written at relpath; same_content(path, relpath)
    says whether an accepted file holds exactly what the valid one does (None: a human-edited kind,
    where another valid file is fine)."""
    rng = random.Random(f"{SEED}-{kind}")
    scratch = world["root"] / f"{kind}-scratch"
    scratch.mkdir()
    cases, folders = [], {}
    for index, (what, relpath, damaged) in enumerate(make_cases(rng, scratch)):
        folder = world["root"] / f"{kind}-{index:02d}"
        folder.mkdir()
        argv = prepare(folder)
        target = folder / relpath
        target.write_bytes(damaged)
        folders[str(index)] = (folder, what, target, relpath, snapshot(folder))
        cases.append({"id": str(index), "argv": argv, "cwd": str(folder)})
    results = run_cases(cases)
    counts = {"cases": len(cases), "refused": 0, "accepted": 0}
    accepted = []
    for case_id, (folder, what, target, relpath, before) in folders.items():
        result = results[case_id]
        lines = error_lines(result["stderr"])
        where = f"{kind}, {what}: exit {result['code']}, stderr {result['stderr'][-1500:]!r}"
        if result["code"] == 2:
            assert len(lines) == 1 and "Traceback" not in result["stderr"], where
            assert str(target) in lines[0], f"{where}: the error does not name {target}"
            assert result["stdout"] == "", where
            assert snapshot(folder) == before, f"{where}: the command left files behind or changed them"
            counts["refused"] += 1
        else:
            assert result["code"] == 0, where
            assert what.startswith((RANDOM, TRUNCATED)), f"{where}: a {kind} damaged on purpose was accepted"
            if same_content is not None:
                assert same_content(target, relpath), (
                    f"{where}: a damaged {kind} was accepted with other content"
                )
            counts["accepted"] += 1
            accepted.append(what)
    print(f"fuzz {kind}: {counts}; accepted: {accepted}")
    return counts


def _episode_cases(valid: Path):
    def make(rng, scratch):
        data = valid.read_bytes()
        cases = random_flips(data, rng) + ranges_flips(data, hdf5_ranges(valid), rng)
        cases += truncations(data, rng) + hdf5_wrong_types(valid, scratch)
        return [(what, valid.name, damaged) for what, damaged in cases]

    return make


def _same_hdf5(valid: Path):
    original = hdf5_content(valid)
    return lambda damaged, relpath: hdf5_content(damaged) == original


def test_fuzz_demo_files(world):
    place = world["place"]

    def prepare(folder):
        argv = [*world["pretrain"], "--out", str(folder / "model")]
        return [str(folder / place.name) if a == str(place) else a for a in argv]

    counts = fuzz(world, "demo", _episode_cases(place), prepare, _same_hdf5(place))
    assert counts["refused"] >= counts["cases"] // 2


def _adapt_argv(world, folder, base=None, replay=None):
    return ["adapt", "--method", "ALTER", "--base", str(base or world["base"]), "--collab", str(world["collab"]),
            "--budget", "2", "--replay", *map(str, replay or world["replay"]), "--scale", str(world["scale"]),
            "--threads", "1", "--out", str(folder / "run")]  # fmt: skip


def test_fuzz_replay_files(world):
    valid = world["replay"][0]

    def prepare(folder):
        return _adapt_argv(world, folder, replay=[folder / valid.name, world["replay"][1]])

    counts = fuzz(world, "replay", _episode_cases(valid), prepare, _same_hdf5(valid))
    assert counts["refused"] >= counts["cases"] // 2


def safetensors_ranges(data: bytes) -> dict[str, tuple[int, int]]:
    """The header's length, the JSON header, and the bytes of a few tensors."""
    size = int.from_bytes(data[:8], "little")
    header = json.loads(data[8 : 8 + size])
    ranges = {"the header length": (0, 8), "the JSON header": (8, 8 + size)}
    tensors = [(name, entry) for name, entry in sorted(header.items()) if name != "__metadata__"]
    for name, entry in tensors[:: max(1, len(tensors) // 6)]:
        lo, hi = entry["data_offsets"]
        if hi > lo:
            ranges[f"tensor {name}"] = (8 + size + lo, 8 + size + hi)
    return ranges


def test_fuzz_checkpoints(world):
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    from alter.checkpoints import CHECKPOINT_CHECKSUM
    from alter.integrity import tensors_sha256

    valid = world["base"] / "model.safetensors"

    def make(rng, scratch):
        data = valid.read_bytes()
        cases = (
            random_flips(data, rng)
            + ranges_flips(data, safetensors_ranges(data), rng)
            + truncations(data, rng)
        )
        with safe_open(str(valid), "pt") as handle:
            config = json.loads(handle.metadata()["config"])
        tensors = load_file(str(valid))
        name = max(tensors, key=lambda k: tensors[k].numel())
        edits = {
            f"{name} one row short": ({**tensors, name: tensors[name][:-1]}, config),
            f"{name} missing": ({k: v for k, v in tensors.items() if k != name}, config),
            f"{name} as float64": ({**tensors, name: tensors[name].double()}, config),
            "model.d_model as a string": (
                tensors,
                {**config, "model": {**config["model"], "d_model": "wide"}},
            ),
            "no model config": (tensors, {k: v for k, v in config.items() if k != "model"}),
            "a checkpoint of another format": (tensors, {**config, "format": "something-else"}),
        }
        for what, (edited, edited_config) in edits.items():
            text = json.dumps(edited_config, sort_keys=True)
            save_file(edited, str(scratch / "edit.safetensors"),
                      metadata={"config": text, CHECKPOINT_CHECKSUM: tensors_sha256(edited, text)})  # fmt: skip
            cases.append(
                (f"wrong type: {what} (checksum made to match)", (scratch / "edit.safetensors").read_bytes())
            )
        return [(what, "base/model.safetensors", damaged) for what, damaged in cases]

    def prepare(folder):
        shutil.copytree(world["base"], folder / "base")
        return _adapt_argv(world, folder, base=folder / "base")

    def same(damaged, relpath):
        try:
            a, b = load_file(str(valid)), load_file(str(damaged))
        except Exception:  # whatever safetensors makes of the damaged file
            return False
        return a.keys() == b.keys() and all(a[k].dtype == b[k].dtype and a[k].equal(b[k]) for k in a)

    counts = fuzz(world, "checkpoint", make, prepare, same)
    assert counts["refused"] >= counts["cases"] // 2


def test_fuzz_resume_states(world):
    import torch

    from alter.integrity import nested_sha256
    from alter.train import STATE_CHECKSUM

    valid = world["base"] / "train_state.pt"
    original = torch.load(valid, weights_only=True)

    def make(rng, scratch):
        data = valid.read_bytes()
        cases = random_flips(data, rng) + truncations(data, rng)
        clean = {k: v for k, v in original.items() if k != STATE_CHECKSUM}
        first = max(clean["model"], key=lambda k: clean["model"][k].numel())
        edits = {
            "step as a string": {**clean, "step": "two"},
            "no optimiser": {k: v for k, v in clean.items() if k != "optimizer"},
            f"model {first} one row short": {
                **clean,
                "model": {**clean["model"], first: clean["model"][first][:-1]},
            },
            "a list, not a state": [1, 2, 3],
        }
        for what, state in edits.items():
            if isinstance(state, dict):
                state = {**state, STATE_CHECKSUM: nested_sha256(state)}
            torch.save(state, scratch / "edit.pt")
            cases.append((f"wrong type: {what} (checksum made to match)", (scratch / "edit.pt").read_bytes()))
        return [(what, "run/train_state.pt", damaged) for what, damaged in cases]

    def prepare(folder):
        shutil.copytree(world["base"], folder / "run")
        return [*world["pretrain"], "--out", str(folder / "run")]

    def same(damaged, relpath):
        try:
            state = torch.load(damaged, weights_only=True)
        except Exception:  # whatever torch makes of the damaged file
            return False
        return isinstance(state, dict) and nested_sha256(state) == nested_sha256(original)

    counts = fuzz(world, "resume state", make, prepare, same)
    assert counts["refused"] >= counts["cases"] // 2


def test_fuzz_scale_yaml(world):
    valid = world["scale"]
    config = yaml.safe_load(valid.read_text())

    def make(rng, scratch):
        data = valid.read_bytes()
        cases = random_flips(data, rng) + truncations(data, rng)
        edits = {
            "train.steps as a string": ("train", "steps", "many"),
            "model.depth negative": ("model", "depth", -1),
            "threads a list": (None, "threads", [1, 2]),
            "model a number": (None, "model", 3),
            "an unknown key": ("adapt", "bogus", 1),
            "eval.replan_every beyond the horizon": ("eval", "replan_every", 999),
        }
        for what, (section, key, value) in edits.items():
            edited = copy.deepcopy(config)
            (edited[section] if section else edited)[key] = value
            cases.append((f"wrong type: {what}", yaml.safe_dump(edited).encode()))
        cases.append(("a YAML list, not a mapping", b"- 1\n- 2\n"))
        return [(what, "fuzz.yaml", damaged) for what, damaged in cases]

    def prepare(folder):
        return ["config", "--scale", str(folder / "fuzz.yaml")]

    counts = fuzz(world, "scale YAML", make, prepare)
    assert counts["refused"] >= counts["cases"] // 2


def test_fuzz_trial_logs(world):
    valid = ROOT / "data/hardware/trials.csv"

    def make(rng, scratch):
        data = valid.read_bytes()
        cases = random_flips(data, rng) + truncations(data, rng)
        lines = data.decode().splitlines(keepends=True)
        edits = {
            "trial as a word": lines[0] + lines[1].replace(",1,", ",one,", 1),
            "success maybe": lines[0] + lines[1].replace(",yes,", ",maybe,", 1),
            "an unknown method": lines[0] + "Robot" + lines[1][4:],
            "no header": "".join(lines[1:]),
            "a duplicate trial": lines[0] + lines[1] + lines[1],
            "a NUL byte": lines[0] + lines[1][:5] + "\0" + lines[1][5:],
        }
        cases += [(f"wrong type: {what}", text.encode()) for what, text in edits.items()]
        return [(what, "trials.csv", damaged) for what, damaged in cases]

    def prepare(folder):
        return [
            "hardware",
            "validate",
            "--log",
            str(folder / "trials.csv"),
            "--out",
            str(folder / "summary.json"),
        ]

    counts = fuzz(world, "trial log", make, prepare)
    assert counts["refused"] >= counts["cases"] // 2


def test_fuzz_evaluation_json_read_by_the_tables(world):
    from alter.io import CHECKSUM_KEY, with_checksum

    results = world["root"] / "results"
    files = sorted(p.relative_to(results) for p in results.rglob("*.json") if "eval" in p.parts)

    def make(rng, scratch):
        cases = []
        for n in range(RANDOM_FLIPS):
            name = files[rng.randrange(len(files))]
            what, damaged = flip_case((results / name).read_bytes(), rng, FLIP_COUNTS[n % len(FLIP_COUNTS)])
            cases.append((f"{what} of {name}", f"results/{name}", damaged))
        for n in range(TRUNCATIONS):
            name = files[rng.randrange(len(files))]
            what, damaged = truncations((results / name).read_bytes(), rng)[n]
            cases.append((f"{what} of {name}", f"results/{name}", damaged))
        coordination, selection = "eval/ALTER/L/2/coordination.json", "eval/FS/L/2/selection.json"
        panel = json.loads((results / coordination).read_text())
        chosen = json.loads((results / selection).read_text())
        edits = [
            (coordination, "successes as a string", {**panel, "successes": "3"}),
            (coordination, "more successes than episodes", {**panel, "successes": 9}),
            (coordination, "episodes zero", {**panel, "episodes": 0}),
            (coordination, "per_episode an object", {**panel, "per_episode": {}}),
            (coordination, "no successes", {k: v for k, v in panel.items() if k != "successes"}),
            (
                coordination,
                "subgoals.episodes negative",
                {**panel, "subgoals": {**panel["subgoals"], "episodes": -1}},
            ),
            (selection, "chosen step not among the checkpoints", {**chosen, "chosen": {"step": 77}}),
            (selection, "checkpoints empty", {**chosen, "checkpoints": []}),
        ]
        for name, what, data in edits:
            resealed = with_checksum({k: v for k, v in data.items() if k != CHECKSUM_KEY})
            cases.append(
                (
                    f"wrong type: {what} (checksum made to match)",
                    f"results/{name}",
                    json.dumps(resealed).encode(),
                )
            )
        unsealed = {k: v for k, v in panel.items() if k != CHECKSUM_KEY}
        cases.append(("no checksum", f"results/{coordination}", json.dumps(unsealed).encode()))
        return cases

    def prepare(folder):
        shutil.copytree(results, folder / "results")
        return ["tables", "--scale", "smoke", "--hardware", str(folder / "results/hardware.json"),
                "--reference", str(ROOT / "data/reference/paper.csv"), "--results", str(folder / "results"),
                "--runs", *world["runs"], "--primary-size", "L", "--ablation-budget", "2", "--out", str(folder / "tables")]  # fmt: skip

    def same(damaged, relpath):
        return json.loads(damaged.read_text()) == json.loads((world["root"] / relpath).read_text())

    counts = fuzz(world, "evaluation JSON", make, prepare, same)
    assert counts["refused"] >= counts["cases"] // 2


def test_every_valid_input_passes_the_same_commands(world):
    """The fuzz tests' commands succeed on the undamaged inputs (else every case would be refused anyway)."""
    folder = world["root"] / "valid"
    folder.mkdir()
    assert main([*world["pretrain"], "--steps", "1", "--out", str(folder / "model")]) == 0
    assert main(_adapt_argv(world, folder)) == 0
    assert main(["config", "--scale", str(world["scale"])]) == 0
    log = ROOT / "data/hardware/trials.csv"
    assert main(["hardware", "validate", "--log", str(log), "--out", str(folder / "summary.json")]) == 0
    results = world["root"] / "results"
    assert main(["tables", "--scale", "smoke", "--hardware", str(results / "hardware.json"), "--reference",
                 str(ROOT / "data/reference/paper.csv"), "--results", str(results), "--runs", *world["runs"],
                 "--primary-size", "L", "--ablation-budget", "2", "--out", str(folder / "tables")]) == 0  # fmt: skip
    assert (folder / "tables" / "coordination.csv").exists()
