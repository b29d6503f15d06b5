"""Training samples for the diffusion policy: (one agent's observation o^i_t, its action chunk a^i_{t:t+H}).

Episodes are read once from HDF5 files in the robomimic layout (alter.data.store, every dataset
checked against its checksum as it is read) into flat in-memory arrays:

    file attrs: task, n_agents, obs keys
    data/demo_K/obs/agent{i}_state    (T, S) float32
    data/demo_K/obs/agent{i}_proprio  (T, P) float32
    data/demo_K/obs/agent{i}_rgb      (T, H, W, 3) uint8   (optional)
    data/demo_K/actions               (T, 7 n_agents) float32; agent i owns columns 7i:7i+7
    data/demo_K attrs: task, mode, seed, length, success, n_agents

Each agent of each episode is one *stream*. `ChunkSampler` draws samples hierarchically,
task -> mode -> episode -> agent -> timestep, each level uniform, and pads action chunks at the
episode end by repeating the last action. Drawing the task first gives every task the same share of
rows whatever its number of modes (place-return has 4, wipe-return 2: uniform (task, mode) groups
would give place-return two thirds). A sample holds exactly one stream's observation and
that same stream's actions, so no sample contains another agent's observation.

Sampling is a few numpy gathers on the in-memory arrays, driven by a seed per batch
(`sample(n, seed)`), so a training step at step k draws the same batch whether or not the run
was resumed, and the batch of step k + 1 can be drawn in a background thread.

`Normaliser` (z-score or min-max scaling, in buffers) lives inside the policy; `normalisers_from` fits the action
and state/proprio normalisers on a dataset.
"""

import os
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor, nn

from alter.errors import AlterError

ACTION_DIM = 7
LOW_DIM_KEYS = ("state", "proprio")


@dataclass
class Stream:
    """One agent's observations and actions over one episode."""

    task: str
    mode: str
    episode: str  # "file.hdf5:demo_K"
    agent: int
    obs: dict[str, np.ndarray]  # key -> (T, ...)
    actions: np.ndarray  # (T, 7)

    @property
    def length(self) -> int:
        return len(self.actions)


def read_streams(
    paths: Sequence[str | os.PathLike], obs_keys: Sequence[str], only_successful: bool = False
) -> list[Stream]:
    """Read every agent stream of every demo in `paths` (only the observation keys asked for).

    Every dataset of every demo is read and checked (alter.data.store.iter_demos), the keys not asked
    for too: a damaged file is refused, whichever of its datasets is damaged."""
    from alter.data.store import iter_demos

    streams: list[Stream] = []
    for path in paths:
        for demo in iter_demos(path):
            attrs, name = demo["attrs"], demo["name"]
            if only_successful and not attrs["success"]:
                continue
            actions = demo["actions"]  # (T, 7 n_agents) float32: the store checks dtype and width
            for agent in range(actions.shape[1] // ACTION_DIM):
                obs = {}
                for key in obs_keys:
                    dataset = f"agent{agent}_{key}"
                    if dataset not in demo["obs"]:
                        raise AlterError(
                            f"{path}:data/{name}/obs has no {dataset}; the policy needs observation keys "
                            f"{list(obs_keys)} (write them when collecting, or change model.obs_keys)"
                        )
                    obs[key] = demo["obs"][dataset]
                cols = actions[:, ACTION_DIM * agent : ACTION_DIM * (agent + 1)]
                streams.append(
                    Stream(
                        attrs["task"],
                        attrs["mode"],
                        f"{os.path.basename(path)}:{name}",
                        agent,
                        obs,
                        cols.copy(),
                    )
                )
    if not streams:
        raise AlterError(
            f"{', '.join(map(str, paths))}: no episodes found (only_successful={only_successful})"
        )
    return streams


def observation_dims(streams: Sequence[Stream]) -> dict[str, int]:
    """state_dim / proprio_dim / image_size as found in the data (for ModelConfig)."""
    first = streams[0].obs
    dims = {}
    if "state" in first:
        dims["state_dim"] = int(first["state"].shape[1])
    if "proprio" in first:
        dims["proprio_dim"] = int(first["proprio"].shape[1])
    if "rgb" in first:
        dims["image_size"] = int(first["rgb"].shape[1])
    return dims


def chunk_indices(start: np.ndarray, length: np.ndarray, t: np.ndarray, horizon: int) -> np.ndarray:
    """Flat row indices of a^i_{t:t+H}: start + min(t + k, T - 1), k < H (edge padding at the end)."""
    steps = t[:, None] + np.arange(horizon)[None, :]
    return start[:, None] + np.minimum(steps, length[:, None] - 1)


@dataclass
class ChunkSampler:
    """Hierarchical sampler over streams held in flat arrays (see the module docstring)."""

    streams: Sequence[Stream]
    horizon: int
    obs: dict[str, np.ndarray] = field(init=False)
    actions: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        keys = list(self.streams[0].obs)
        self.obs = {key: np.concatenate([s.obs[key] for s in self.streams]) for key in keys}
        self.actions = np.concatenate([s.actions for s in self.streams]).astype(np.float32)
        lengths = np.array([s.length for s in self.streams], dtype=np.int64)
        self.stream_start = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        self.stream_length = lengths
        # hierarchy: group (task, mode) -> episode -> agent stream
        episodes: dict[tuple[str, str], dict[str, list[int]]] = defaultdict(dict)
        for index, stream in enumerate(self.streams):
            episodes[(stream.task, stream.mode)].setdefault(stream.episode, []).append(index)
        self.groups = sorted(episodes)
        self.tasks = sorted({task for task, _ in self.groups})
        group_task = np.array([self.tasks.index(task) for task, _ in self.groups], dtype=np.int64)
        self.task_groups = np.array([np.sum(group_task == k) for k in range(len(self.tasks))], dtype=np.int64)
        # groups are sorted by task, so a task's groups are consecutive
        self.task_first_group = np.concatenate([[0], np.cumsum(self.task_groups)[:-1]]).astype(np.int64)
        episode_streams = [streams for g in self.groups for streams in episodes[g].values()]
        n_episodes = [len(episodes[g]) for g in self.groups]
        self.group_first_episode = np.concatenate([[0], np.cumsum(n_episodes)[:-1]]).astype(np.int64)
        self.group_episodes = np.array(n_episodes, dtype=np.int64)
        self.episode_first_stream = np.array([s[0] for s in episode_streams], dtype=np.int64)
        self.episode_agents = np.array([len(s) for s in episode_streams], dtype=np.int64)
        for streams in episode_streams:  # agents of an episode are consecutive streams
            assert streams == list(range(streams[0], streams[0] + len(streams)))

    @property
    def n_samples(self) -> int:
        return len(self.actions)

    def sample_streams(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(stream index, timestep) of n samples: task -> mode -> episode -> agent -> timestep, uniform."""
        if len(self.tasks) == 1:
            group = rng.integers(len(self.groups), size=n)
        else:
            task = rng.integers(len(self.tasks), size=n)
            group = self.task_first_group[task] + (rng.random(n) * self.task_groups[task]).astype(np.int64)
        episode = self.group_first_episode[group] + (rng.random(n) * self.group_episodes[group]).astype(
            np.int64
        )
        agent = (rng.random(n) * self.episode_agents[episode]).astype(np.int64)
        stream = self.episode_first_stream[episode] + agent
        t = (rng.random(n) * self.stream_length[stream]).astype(np.int64)
        return stream, t

    def sample(self, n: int, seed: int | Sequence[int] | np.random.Generator) -> dict[str, np.ndarray]:
        """A batch: obs keys -> (n, ...) and "actions" -> (n, H, 7), plus "stream" and "t" indices."""
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        stream, t = self.sample_streams(n, rng)
        start, length = self.stream_start[stream], self.stream_length[stream]
        batch = {key: values[start + t] for key, values in self.obs.items()}
        batch["actions"] = self.actions[chunk_indices(start, length, t, self.horizon)]
        batch["stream"], batch["t"] = stream, t
        return batch


@dataclass
class MixedSampler:
    """Fixed per-step composition of several samplers (e.g. 256 two-arm + 256 single-arm rows).

    `batch["source"]` says which sampler each row came from (0, 1, ... in the order given).
    """

    parts: Sequence[tuple[ChunkSampler, int]]

    @property
    def batch_size(self) -> int:
        return sum(count for _, count in self.parts)

    def sample(self, seed: int | Sequence[int]) -> dict[str, np.ndarray]:
        seeds = np.random.SeedSequence(seed).spawn(len(self.parts))
        batches = [
            sampler.sample(count, np.random.default_rng(s))
            for (sampler, count), s in zip(self.parts, seeds, strict=True)
        ]
        keys = set.intersection(*(set(b) for b in batches))
        out = {key: np.concatenate([b[key] for b in batches]) for key in keys}
        out["source"] = np.concatenate([np.full(count, i) for i, (_, count) in enumerate(self.parts)])
        return out


class Normaliser(nn.Module):
    """Affine scaling with stored statistics: normalise(x) = (x - mean) / std, unnormalise(z) = z std + mean.

    `fit` sets them as a z-score (the rows' mean and standard deviation) or, with kind "range", as
    the centre and half-width of the rows' min-max, so that every training row lies in [-1, 1]. The
    buffers keep their names either way, so a checkpoint stores both kinds alike.
    """

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, values: np.ndarray, min_std: float = 1e-2, kind: str = "zscore") -> "Normaliser":
        """Fit on rows of `values` (N, dim); the scale is floored at min_std (constant dims stay finite)."""
        values = np.asarray(values, dtype=np.float64).reshape(-1, self.mean.numel())
        if kind == "zscore":
            centre, scale = values.mean(0), values.std(0)
        elif kind == "range":
            low, high = values.min(0), values.max(0)
            centre, scale = (high + low) / 2, (high - low) / 2
        else:
            raise ValueError(f"normaliser kind {kind!r}: choose zscore or range")
        self.mean.copy_(torch.from_numpy(centre))
        self.std.copy_(torch.from_numpy(np.maximum(scale, min_std)))
        return self

    def normalise(self, x: Tensor) -> Tensor:
        return (x - self.mean) / self.std

    def unnormalise(self, z: Tensor) -> Tensor:
        return z * self.std + self.mean


def normalisers_from(sampler: ChunkSampler, obs_norm: str = "zscore") -> dict[str, Normaliser]:
    """Action normaliser (a z-score: EDM's sigma_data = 1 assumes unit-variance actions) and one per
    low-dimensional observation key of kind `obs_norm` (ModelConfig.obs_norm), fitted on every row."""
    out = {"actions": Normaliser(ACTION_DIM).fit(sampler.actions)}
    for key in LOW_DIM_KEYS:
        if key in sampler.obs:
            out[key] = Normaliser(sampler.obs[key].shape[1]).fit(sampler.obs[key], kind=obs_norm)
    return out
