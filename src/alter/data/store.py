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

Integrity (format version 2): every dataset is written with HDF5's Fletcher-32 filter (any HDF5
reader detects a damaged chunk) and carries `sha256`, the digest of its dtype, shape and values
(alter.integrity.array_sha256); every group carries `attrs_sha256`, the digest of its other
attributes and of the names of its members. The readers here (`validate`, `iter_demos`, `read_demo`,
`demo_attributes`, and through them alter.data.sampler) recompute every digest they pass, so a
flipped byte anywhere in what a file holds is one AlterError naming the file and the dataset or group.
"""

import contextlib
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from alter.errors import AlterError
from alter.integrity import array_sha256, json_sha256
from alter.io import atomic_path
from alter.provenance import package_versions

FORMAT = "alter-episodes"
FORMAT_VERSION = 2  # 2: Fletcher-32 and sha256 checksums on every dataset and group
COMPRESSION = {"compression": "gzip", "compression_opts": 4, "fletcher32": True}
DATASET_CHECKSUM = "sha256"
GROUP_CHECKSUM = "attrs_sha256"
DEMO_RE = re.compile(r"^demo_(\d+)$")
REQUIRED_FILE_ATTRS = ("format", "format_version", "task", "n_agents", "obs_keys")
DEMO_DATASETS = ("actions", "rewards", "dones", "states")
DATASET_DTYPES = {"actions": np.float32, "rewards": np.float32, "dones": np.uint8, "states": np.float64}
OBS_DTYPES = {"state": np.float32, "proprio": np.float32, "rgb": np.uint8}
FIX = "delete it and rerun the stage that wrote it (`alter demos`, or `alter distill` for replay)"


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
        value = value.decode(errors="replace")
    if isinstance(value, str) and value[:1] in "[{":
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    if isinstance(value, np.generic):
        return value.item()
    return value


# --- checksums ----------------------------------------------------------------------------------
def _attr_token(value: Any) -> list:
    """An attribute value as h5py returns it, in a form JSON can hash without losing its type."""
    if isinstance(value, np.ndarray):
        return ["array", array_sha256(value)]
    if isinstance(value, np.generic):
        return [value.dtype.str, repr(value.item())]
    if isinstance(value, bytes):
        return ["bytes", value.hex()]
    return [type(value).__name__, repr(value)]


def _group_digest(group: h5py.Group) -> str:
    attrs = {name: _attr_token(value) for name, value in group.attrs.items() if name != GROUP_CHECKSUM}
    return json_sha256({"attrs": attrs, "members": sorted(group.keys())})


def _seal(group: h5py.Group) -> None:
    """Record the checksum of a group's attributes and member names (after its last change)."""
    group.attrs[GROUP_CHECKSUM] = _group_digest(group)


def _dataset(group, name, array):
    array = np.ascontiguousarray(array)
    dataset = group.create_dataset(
        name, data=array, chunks=array.shape if array.size else None, **COMPRESSION
    )
    dataset.attrs[DATASET_CHECKSUM] = array_sha256(array)
    return dataset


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
            # wipe demos of an expert with recoveries: the times it picked a lost sponge up again
            **({"recoveries": int(episode.recoveries)} if getattr(episode, "recoveries", 0) else {}),
        }
        for key, value in attrs.items():
            group.attrs[key] = _to_attr(value)
        _seal(obs)
        _seal(group)
        self._count += 1
        self._total += length
        return name

    def close(self, extra: dict | None = None) -> None:
        """Finish the file (final attributes and checksums) and move it into place."""
        self.extra.update(extra or {})
        for key, value in self.extra.items():
            self._file.attrs[key] = _to_attr(value)
        self._file.attrs["n_demos"] = self._count
        self._data.attrs["total"] = self._total
        self._data.attrs["env_args"] = json.dumps(
            {"env_name": self.meta["task"], "env_kwargs": self.meta}, sort_keys=True
        )
        _seal(self._data)
        _seal(self._file)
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
# h5py raises these (not only OSError) when the file's metadata or a chunk is damaged
_HDF5_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError, IndexError, UnicodeDecodeError)


@contextlib.contextmanager
def _reading(path, where: str) -> Iterator[None]:
    """Turn an h5py failure while reading `where` into one AlterError naming the file and the place."""
    try:
        yield
    except AlterError:
        raise
    except _HDF5_ERRORS as error:
        detail = str(error).splitlines()[0] if str(error) else error.__class__.__name__
        raise AlterError(f"{path}: {where} is unreadable ({detail}): the file is damaged; {FIX}") from None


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
            f"{path}: not a readable HDF5 file ({error.__class__.__name__}: truncated or corrupt?); {FIX}"
        ) from None


def _member(path, group: h5py.Group, key: str, where: str) -> h5py.Group:
    """Group `key` of `group`; AlterError naming `where` if it cannot be opened or is not a group."""
    with _reading(path, where):
        member = group[key]
    if not isinstance(member, h5py.Group):
        raise AlterError(f"{path}: {where} is not a group; {FIX}")
    return member


def _check_group(path, group: h5py.Group, where: str) -> None:
    with _reading(path, where):
        stored = _from_attr(group.attrs.get(GROUP_CHECKSUM, ""))
        if stored != _group_digest(group):
            raise AlterError(
                f"{path}: {where} (its attributes or members) does not match its checksum: "
                f"the file is damaged; {FIX}"
            )


def _read_dataset(path, group: h5py.Group, key: str) -> np.ndarray:
    """All of dataset `key` of `group`, its checksum verified (HDF5 checks each chunk's Fletcher-32)."""
    where = f"{group.name}/{key}".lstrip("/")
    with _reading(path, where):
        dataset = group[key]
        if not isinstance(dataset, h5py.Dataset):
            raise AlterError(f"{path}: {where} is not a dataset; {FIX}")
        values = dataset[()]
        stored = _from_attr(dataset.attrs.get(DATASET_CHECKSUM, ""))
    if not isinstance(values, np.ndarray) or stored != array_sha256(values):
        raise AlterError(f"{path}: {where} does not match its checksum: the file is damaged; {FIX}")
    return values


def _check_header(path, f: h5py.File, task: str | None) -> dict:
    """The file's attributes (decoded), after its format, version, checksum and task are checked."""
    with _reading(path, "the file's attributes"):
        meta = {k: _from_attr(v) for k, v in f.attrs.items() if k != GROUP_CHECKSUM}
        sealed = GROUP_CHECKSUM in f.attrs
    if meta.get("format") != FORMAT and not sealed:
        missing = [k for k in REQUIRED_FILE_ATTRS if k not in meta]
        raise AlterError(f"{path}: not an {FORMAT} file (missing attrs {missing}); {FIX}")
    if meta.get("format") == FORMAT and meta.get("format_version") != FORMAT_VERSION:
        raise AlterError(
            f"{path}: format version {meta.get('format_version')}, this code reads {FORMAT_VERSION}; {FIX}"
        )
    _check_group(path, f, "the root group")
    missing = [k for k in REQUIRED_FILE_ATTRS if k not in meta]
    if missing:
        raise AlterError(f"{path}: not an {FORMAT} file (missing attrs {missing}); {FIX}")
    if not isinstance(meta["task"], str) or not isinstance(meta["obs_keys"], list):
        raise AlterError(f"{path}: attributes task / obs_keys have the wrong types; {FIX}")
    if not isinstance(meta["n_agents"], int) or isinstance(meta["n_agents"], bool) or meta["n_agents"] < 1:
        raise AlterError(
            f"{path}: attribute n_agents = {meta['n_agents']!r} is not a positive integer; {FIX}"
        )
    if task is not None and meta["task"] != task:
        raise AlterError(
            f"{path}: holds task {meta['task']!r}, expected {task!r}; point the config at a {task} file"
        )
    with _reading(path, "data"):
        has_data = "data" in f
    if not has_data:
        raise AlterError(f"{path}: no 'data' group; {FIX}")
    data = _member(path, f, "data", "data")
    _check_group(path, data, "data")
    with _reading(path, "data"):
        names = sorted((k for k in data if DEMO_RE.match(k)), key=demo_sort_key)
    if "n_demos" in meta and len(names) != meta["n_demos"]:
        raise AlterError(
            f"{path}: {len(names)} demos but n_demos = {meta['n_demos']} (incomplete write); {FIX}"
        )
    meta["_demos"] = names
    return meta


def demo_sort_key(name: str) -> int:
    match = DEMO_RE.match(name)
    return int(match.group(1)) if match else -1


def list_demos(path) -> list[str]:
    """Names of the demos in file order (demo_0, demo_1, ...); the file's checksums of attributes verified."""
    with _open(path) as f:
        return _check_header(path, f, None)["_demos"]


def read_meta(path) -> dict:
    """File attributes (JSON values decoded), their checksum verified."""
    with _open(path) as f:
        meta = _check_header(path, f, None)
    meta.pop("_demos")
    return meta


def _demo_name(names: list[str], key: int | str, path) -> str:
    if isinstance(key, str) and key in names:
        return key
    if isinstance(key, (int, np.integer)) and 0 <= int(key) < len(names):
        return names[int(key)]
    raise AlterError(f"{path}: no demo {key!r} (it holds {len(names)} demos, demo_0..demo_{len(names) - 1})")


def _demo_attrs(path, group: h5py.Group, meta: dict) -> dict:
    """A demo's attributes (decoded), checked against its checksum and for the types readers rely on."""
    where = group.name.lstrip("/")
    _check_group(path, group, where)
    with _reading(path, where):
        attrs = {k: _from_attr(v) for k, v in group.attrs.items() if k != GROUP_CHECKSUM}
    expected = {"task": str, "mode": str, "length": int, "success": bool}
    for key, kind in expected.items():
        value = attrs.get(key)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise AlterError(f"{path}: {where} attribute {key} = {value!r} is not a {kind.__name__}; {FIX}")
    if attrs["length"] < 1:
        raise AlterError(f"{path}: {where} attribute length = {attrs['length']} is not positive; {FIX}")
    if attrs.get("n_agents", meta["n_agents"]) != meta["n_agents"]:
        raise AlterError(
            f"{path}: {where} has n_agents = {attrs['n_agents']!r}, the file {meta['n_agents']}; {FIX}"
        )
    return attrs


def _check_shape(path, where: str, values: np.ndarray, dtype, length: int, ndim: int, width=None) -> None:
    if values.dtype != dtype or values.ndim != ndim or values.shape[0] != length:
        raise AlterError(
            f"{path}: {where} is {values.dtype} {values.shape}, expected {np.dtype(dtype)} with {ndim} axes "
            f"and {length} rows; {FIX}"
        )
    if width is not None and values.shape[-1] != width:
        raise AlterError(f"{path}: {where} is {values.shape} wide, expected {width} in its last axis; {FIX}")


def _read_checked_demo(path, f: h5py.File, name: str, meta: dict) -> dict:
    """One demo, every checksum verified and every dataset checked against `length` and its dtype."""
    where = f"data/{name}"
    group = _member(path, _member(path, f, "data", "data"), name, where)
    attrs = _demo_attrs(path, group, meta)
    length, n_agents = attrs["length"], meta["n_agents"]
    with _reading(path, where):
        members = set(group)
    missing = [key for key in ("obs", *DEMO_DATASETS) if key not in members]
    if missing:
        raise AlterError(f"{path}: {where}: missing '{missing[0]}'; {FIX}")
    obs_group = _member(path, group, "obs", f"{where}/obs")
    _check_group(path, obs_group, f"{where}/obs")
    expected = [f"agent{a}_{k}" for a in range(n_agents) for k in ["state", "proprio"]]
    expected += [f"agent{a}_rgb" for a in range(n_agents) if "rgb" in meta["obs_keys"]]
    with _reading(path, f"{where}/obs"):
        keys = list(obs_group)
    missing = [key for key in expected if key not in keys]
    if missing:
        raise AlterError(f"{path}: {where}/obs: missing '{missing[0]}'; {FIX}")
    obs = {}
    for key in keys:
        values = _read_dataset(path, obs_group, key)
        kind = key.split("_", 1)[-1]
        ndim, width = (4, 3) if kind == "rgb" else (2, None)
        _check_shape(
            path, f"{where}/obs/{key}", values, OBS_DTYPES.get(kind, values.dtype), length, ndim, width
        )
        obs[key] = values
    arrays = {}
    for key in DEMO_DATASETS:
        arrays[key] = _read_dataset(path, group, key)
        ndim = 2 if key in ("actions", "states") else 1
        width = 7 * n_agents if key == "actions" else None
        _check_shape(path, f"{where}/{key}", arrays[key], DATASET_DTYPES[key], length, ndim, width)
    return {"name": name, "attrs": attrs, "obs": obs, **arrays}


def iter_demos(path, task: str | None = None) -> Iterator[dict]:
    """Every demo in file order (as read_demo returns it), each checksum verified as it is read."""
    with _open(path) as f:
        meta = _check_header(path, f, task)
        for name in meta["_demos"]:
            yield _read_checked_demo(path, f, name, meta)


def read_demo(path, key: int | str) -> dict:
    """One demo as a dict: attrs (decoded), obs {name: array}, actions, rewards, dones, states (verified)."""
    with _open(path) as f:
        meta = _check_header(path, f, None)
        return _read_checked_demo(path, f, _demo_name(meta["_demos"], key, path), meta)


def demo_attributes(path) -> list[tuple[str, dict]]:
    """(name, attributes) of every demo, the attributes' checksums verified (no dataset is read)."""
    with _open(path) as f:
        meta = _check_header(path, f, None)
        data = _member(path, f, "data", "data")
        return [
            (name, _demo_attrs(path, _member(path, data, name, f"data/{name}"), meta))
            for name in meta["_demos"]
        ]


def validate(path, task: str | None = None, deep: bool = True) -> dict:
    """Check an episode file; returns its meta. Raises AlterError naming the file and the fix.

    Always: format, version, task and the checksums of the file's and the data group's attributes.
    `deep`: also every demo, every dataset read in full against its checksum, dtype and length.
    """
    with _open(path) as f:
        meta = _check_header(path, f, task)
        if deep:
            for name in meta["_demos"]:
                _read_checked_demo(path, f, name, meta)
    meta.pop("_demos")
    return meta
