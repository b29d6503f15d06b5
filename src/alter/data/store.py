"""HDF5 episode store in the robomimic layout (docs/data-format.md is the reference).

    file attrs        format, format_version, task, robot, n_agents, obs_keys, image_size,
                      control_freq, max_steps, modes, state_fields, proprio_fields, versions, ...
    data attrs        total (samples), env_args (JSON, robomimic's key)
    data/demo_K/      attrs: task, mode, mode_index, seed, length, num_samples, success, n_agents
        obs/agent{i}_state    (T, STATE_DIM) float32
        obs/agent{i}_proprio  (T, PROPRIO_DIM) float32
        obs/agent{i}_rgb      (T, H, W, 3) uint8 (when recorded)
        actions               (T, 7 n_agents) float32, agent order
        rewards               (T,) float32
        dones                 (T,) uint8
        states                (T, 1 + nq + nv) float64: flattened MuJoCo state before actions[t]

`EpisodeWriter` adds episodes one at a time to a temporary file that only appears under its final
name when the writer closes without error. Datasets are gzip-compressed, one chunk per episode.
"""

import json
import re
from collections.abc import Iterable
from pathlib import Path

import h5py
import numpy as np

from alter.errors import AlterError
from alter.io import atomic_path
from alter.provenance import package_versions

FORMAT = "alter-episodes"
FORMAT_VERSION = 1
COMPRESSION = {"compression": "gzip", "compression_opts": 4}
DEMO_RE = re.compile(r"^demo_(\d+)$")
REQUIRED_FILE_ATTRS = ("format", "format_version", "task", "n_agents", "obs_keys")
DEMO_DATASETS = ("actions", "rewards", "dones", "states")


def env_metadata(env) -> dict:
    """File attributes describing the environment that produced the episodes (an AlterEnv)."""
    from alter.envs.observations import PROPRIO_FIELDS, STATE_FIELDS

    return {
        "task": env.task,
        "robot": env.robot,
        "n_agents": env.n_agents,
        "obs_keys": list(env.obs_keys),
        "image_size": env.image_size,
        "control_freq": env.control_freq,
        "max_steps": env.max_steps,
        "modes": list(env.modes),
        "state_fields": [list(f) for f in STATE_FIELDS],
        "proprio_fields": [list(f) for f in PROPRIO_FIELDS],
    }


def _to_attr(value):
    if isinstance(value, (dict, list, tuple)):
        return json.dumps(value, sort_keys=True)
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    return value


def _from_attr(value):
    if isinstance(value, bytes):
        value = value.decode()
    if isinstance(value, str) and value[:1] in "[{":
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def _dataset(group, name, array):
    array = np.ascontiguousarray(array)
    return group.create_dataset(name, data=array, chunks=array.shape if array.size else None, **COMPRESSION)


class EpisodeWriter:
    """Write episodes incrementally; the file appears at `path` only on a clean `close()`.

    with EpisodeWriter("demos.hdf5", env_metadata(env), extra={"seed": 0}) as writer:
        writer.add(episode)   # an alter.experts.rollout.Episode (or anything with its fields)
    """

    def __init__(self, path, meta: dict, extra: dict | None = None):
        self.path = Path(path)
        self.meta = dict(meta)
        self.extra = dict(extra or {})
        self.n_agents = int(meta["n_agents"])
        self.obs_keys = list(meta["obs_keys"])
        self._atomic = atomic_path(self.path)
        self._tmp = self._atomic.__enter__()
        self._file = h5py.File(self._tmp, "w", track_order=True)
        attrs = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            **self.meta,
            "versions": {name: version or "unknown" for name, version in package_versions().items()},
        }
        for key, value in attrs.items():
            self._file.attrs[key] = _to_attr(value)
        self._data = self._file.create_group("data", track_order=True)
        self._count = 0
        self._total = 0

    def add(self, episode) -> str:
        """Append one episode as data/demo_K; returns the group name."""
        length = len(episode.actions)
        if length == 0:
            raise ValueError("cannot store an empty episode")
        name = f"demo_{self._count}"
        group = self._data.create_group(name, track_order=True)
        obs = group.create_group("obs", track_order=True)
        for agent in range(self.n_agents):
            keys = ["state", "proprio"] + [k for k in self.obs_keys if k == "rgb"]
            for key in keys:
                _dataset(obs, f"agent{agent}_{key}", np.stack([step[agent][key] for step in episode.obs]))
        _dataset(group, "actions", np.asarray(episode.actions, dtype=np.float32))
        _dataset(group, "rewards", np.asarray(episode.rewards, dtype=np.float32))
        _dataset(group, "dones", np.asarray(episode.dones, dtype=np.uint8))
        _dataset(group, "states", np.asarray(episode.states, dtype=np.float64))
        attrs = {
            "task": episode.task,
            "mode": episode.mode_name,
            "mode_index": int(episode.mode),
            "seed": int(episode.seed),
            "length": length,
            "num_samples": length,  # robomimic's name
            "success": bool(episode.success),
            "n_agents": self.n_agents,
            **getattr(episode, "timing", {}),  # two-arm demos: how the arms waited (CoordinationTimer)
        }
        for key, value in attrs.items():
            group.attrs[key] = _to_attr(value)
        self._count += 1
        self._total += length
        return name

    def close(self, extra: dict | None = None) -> None:
        """Finish the file (final attributes) and move it into place."""
        self.extra.update(extra or {})
        for key, value in self.extra.items():
            self._file.attrs[key] = _to_attr(value)
        self._file.attrs["n_demos"] = self._count
        self._data.attrs["total"] = self._total
        self._data.attrs["env_args"] = json.dumps(
            {"env_name": self.meta["task"], "env_kwargs": self.meta}, sort_keys=True
        )
        self._file.close()
        self._atomic.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the temporary file; nothing appears at `path`."""
        try:
            self._file.close()
        finally:
            self._atomic.__exit__(RuntimeError, RuntimeError("aborted"), None)
            Path(self._tmp).unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


# --- reading ----------------------------------------------------------------------------------------
def _open(path) -> h5py.File:
    path = Path(path)
    if not path.exists():
        raise AlterError(
            f"{path}: no such episode file; create it with `alter demos --out {path}` (or fix the path)"
        )
    try:
        return h5py.File(path, "r")
    except OSError as error:
        raise AlterError(
            f"{path}: not a readable HDF5 file ({error.__class__.__name__}: truncated or corrupt?); "
            "delete it and rerun the command that wrote it"
        ) from None


def demo_sort_key(name: str) -> int:
    match = DEMO_RE.match(name)
    return int(match.group(1)) if match else -1


def list_demos(path) -> list[str]:
    """Names of the demos in file order (demo_0, demo_1, ...)."""
    with _open(path) as f:
        if "data" not in f:
            raise AlterError(f"{path}: no 'data' group; this is not an episode file, rerun `alter demos`")
        return sorted((k for k in f["data"] if DEMO_RE.match(k)), key=demo_sort_key)


def read_meta(path) -> dict:
    """File attributes (JSON values decoded)."""
    with _open(path) as f:
        return {k: _from_attr(v) for k, v in f.attrs.items()}


def _demo_name(names: list[str], key: int | str, path) -> str:
    if isinstance(key, str) and key in names:
        return key
    if isinstance(key, (int, np.integer)) and 0 <= int(key) < len(names):
        return names[int(key)]
    raise AlterError(f"{path}: no demo {key!r} (it holds {len(names)} demos, demo_0..demo_{len(names) - 1})")


def read_demo(path, key: int | str) -> dict:
    """One demo as a dict: attrs (decoded), obs {name: array}, actions, rewards, dones, states."""
    names = list_demos(path)
    name = _demo_name(names, key, path)
    with _open(path) as f:
        group = f["data"][name]
        return {
            "name": name,
            "attrs": {k: _from_attr(v) for k, v in group.attrs.items()},
            "obs": {k: group["obs"][k][()] for k in group["obs"]},
            **{k: group[k][()] for k in DEMO_DATASETS},
        }


def iter_demos(path) -> Iterable[dict]:
    for name in list_demos(path):
        yield read_demo(path, name)


def validate(path, task: str | None = None, deep: bool = True) -> dict:
    """Check an episode file; returns its meta. Raises AlterError naming the file and the fix."""
    path = Path(path)
    fix = "delete it and rerun `alter demos` (or the command that wrote it)"
    with _open(path) as f:
        meta = {k: _from_attr(v) for k, v in f.attrs.items()}
        missing = [k for k in REQUIRED_FILE_ATTRS if k not in meta]
        if missing or meta.get("format") != FORMAT:
            raise AlterError(f"{path}: not an {FORMAT} file (missing attrs {missing}); {fix}")
        if int(meta["format_version"]) != FORMAT_VERSION:
            raise AlterError(
                f"{path}: format version {meta['format_version']}, this code reads {FORMAT_VERSION}; {fix}"
            )
        if task is not None and meta["task"] != task:
            raise AlterError(
                f"{path}: holds task {meta['task']!r}, expected {task!r}; point the config at a {task} file"
            )
        if "data" not in f:
            raise AlterError(f"{path}: no 'data' group; {fix}")
        names = [k for k in f["data"] if DEMO_RE.match(k)]
        if "n_demos" in meta and len(names) != int(meta["n_demos"]):
            raise AlterError(
                f"{path}: {len(names)} demos but n_demos = {meta['n_demos']} (incomplete write); {fix}"
            )
        if deep:
            n = int(meta["n_agents"])
            for name in names:
                _validate_demo(path, f["data"][name], n, meta["obs_keys"], fix)
    return meta


def _validate_demo(path, group, n_agents, obs_keys, fix) -> None:
    where = f"{path}: data/{group.name.split('/')[-1]}"
    try:
        length = int(group.attrs["length"])
        for key in DEMO_DATASETS:
            if group[key].shape[0] != length:
                raise AlterError(f"{where}/{key} has {group[key].shape[0]} rows, length says {length}; {fix}")
        if group["actions"].shape[1] != 7 * n_agents:
            raise AlterError(
                f"{where}/actions is {group['actions'].shape}, expected (T, {7 * n_agents}); {fix}"
            )
        for agent in range(n_agents):
            for key in ["state", "proprio"] + [k for k in obs_keys if k == "rgb"]:
                ds = group["obs"][f"agent{agent}_{key}"]
                if ds.shape[0] != length:
                    raise AlterError(
                        f"{where}/obs/agent{agent}_{key} has {ds.shape[0]} rows, expected {length}; {fix}"
                    )
        group["actions"][-1]  # reads (and decompresses) the last chunk: catches corrupt data
    except KeyError as error:
        raise AlterError(f"{where}: missing {error}; {fix}") from None
    except OSError as error:
        raise AlterError(f"{where}: unreadable data ({error}); {fix}") from None
