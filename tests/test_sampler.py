"""Chunk sampler: robomimic-layout reading, edge padding, hierarchical sampling, no cross-agent leakage."""

import time
from pathlib import Path

import numpy as np
import pytest
import torch

from alter.data.sampler import (
    ChunkSampler,
    MixedSampler,
    Normaliser,
    normalisers_from,
    observation_dims,
    read_streams,
)
from alter.errors import AlterError


def write_demo_file(
    path: Path,
    task: str = "place_return",
    n_agents: int = 1,
    episodes: list[tuple[str, int]] | None = None,
    state_dim: int = 5,
    proprio_dim: int = 3,
    image_size: int | None = None,
    first_id: int = 0,
    seed: int = 0,
) -> Path:
    """A tiny episode file (alter.data.store, checksums included) whose values say where they came from.

    For agent i of demo e at time t: state[:3] = action[:3] = (episode id, i, t); the rest is noise.
    `episodes` lists (mode, length) per demo.
    """
    from alter.data.store import EpisodeWriter
    from alter.experts.rollout import Episode

    episodes = episodes or [("m0", 12), ("m1", 7)]
    rng = np.random.default_rng(seed)
    keys = ["state", "proprio"] + (["rgb"] if image_size else [])
    modes = sorted({mode for mode, _ in episodes})
    meta = {"task": task, "n_agents": n_agents, "obs_keys": keys, "modes": modes}
    with EpisodeWriter(path, meta) as writer:
        for index, (mode, length) in enumerate(episodes):
            episode_id = first_id + index
            t = np.arange(length, dtype=np.float32)
            actions = rng.uniform(-1, 1, (length, 7 * n_agents)).astype(np.float32)
            obs: list[dict[str, np.ndarray]] = []
            for agent in range(n_agents):
                code = np.stack([np.full(length, episode_id), np.full(length, agent), t], axis=1)
                state = rng.normal(size=(length, state_dim)).astype(np.float32)
                state[:, :3] = code
                agent_obs = {"state": state}
                agent_obs["proprio"] = rng.normal(size=(length, proprio_dim)).astype(np.float32) + agent
                if image_size:
                    rgb = rng.integers(0, 256, (length, image_size, image_size, 3), dtype=np.uint8)
                    rgb[:, 0, 0, 0] = agent
                    rgb[:, 0, 0, 1] = t.astype(np.uint8)
                    agent_obs["rgb"] = rgb
                obs.append(agent_obs)
                actions[:, 7 * agent : 7 * agent + 3] = code
            writer.add(
                Episode(
                    task=task,
                    mode=modes.index(mode),
                    mode_name=mode,
                    seed=index,
                    success=True,
                    obs=[
                        [{k: v[step] for k, v in agent_obs.items()} for agent_obs in obs]
                        for step in range(length)
                    ],
                    actions=list(actions),
                    rewards=[0.0] * length,
                    dones=[False] * (length - 1) + [True],
                    states=[np.zeros(4)] * length,
                )
            )
    return path


@pytest.fixture
def two_arm_file(tmp_path):
    episodes = [("pad0_side0", 15), ("pad0_side1", 9), ("pad1_side0", 21), ("pad1_side1", 4)]
    return write_demo_file(tmp_path / "collab.hdf5", "place_wipe", 2, episodes, image_size=8)


def test_reads_one_stream_per_agent(two_arm_file):
    streams = read_streams([two_arm_file], ["state", "proprio", "rgb"])
    assert len(streams) == 8
    assert [(s.agent, s.mode) for s in streams[:2]] == [(0, "pad0_side0"), (1, "pad0_side0")]
    assert observation_dims(streams) == {"state_dim": 5, "proprio_dim": 3, "image_size": 8}
    for stream in streams:
        assert np.all(stream.actions[:, 1] == stream.agent)  # agent i owns columns 7i:7i+7


def test_chunks_are_edge_padded_at_the_episode_end(two_arm_file):
    sampler = ChunkSampler(read_streams([two_arm_file], ["state"]), horizon=10)
    batch = sampler.sample(4000, seed=0)
    t, length = batch["t"], sampler.stream_length[batch["stream"]]
    assert np.any(t + 10 > length)  # some chunks run past the end
    expected = np.minimum(t[:, None] + np.arange(10), length[:, None] - 1)
    assert np.array_equal(batch["actions"][:, :, 2], expected)
    last = batch["actions"][:, -1, 3:]  # padding repeats the last action, not zeros
    at_end = t + 9 >= length - 1
    final_rows = sampler.actions[sampler.stream_start[batch["stream"]] + length - 1][:, 3:]
    assert np.array_equal(last[at_end], final_rows[at_end])


def test_each_sample_is_one_agents_observation_and_its_own_actions(two_arm_file):
    sampler = ChunkSampler(read_streams([two_arm_file], ["state", "proprio", "rgb"]), horizon=5)
    batch = sampler.sample(2000, seed=1)
    code = batch["state"][:, :3]
    assert np.array_equal(batch["actions"][:, 0, :2], code[:, :2])  # same episode, same agent
    assert np.array_equal(batch["actions"][:, 0, 2], code[:, 2])  # same timestep
    assert np.array_equal(batch["rgb"][:, 0, 0, 0], code[:, 1].astype(np.uint8))
    assert set(np.unique(code[:, 1])) == {0, 1}


def test_sampling_is_hierarchical_not_proportional_to_length(tmp_path):
    # group "a": one short episode; group "b": five long ones; two agents each.
    episodes = [("a", 5)] + [("b", 200)] * 5
    path = write_demo_file(tmp_path / "x.hdf5", "place_wipe", 2, episodes)
    sampler = ChunkSampler(read_streams([path], ["state"]), horizon=3)
    code = sampler.sample(60_000, seed=2)["state"][:, :3]
    in_a = code[:, 0] == 0
    assert in_a.mean() == pytest.approx(0.5, abs=0.01)  # task/mode level
    counts = np.bincount(code[~in_a, 0].astype(int), minlength=6)[1:]
    assert np.allclose(counts / counts.sum(), 0.2, atol=0.01)  # episode level
    assert (code[:, 1] == 1).mean() == pytest.approx(0.5, abs=0.01)  # agent level
    t_a = code[in_a, 2]
    assert np.allclose(np.bincount(t_a.astype(int)) / len(t_a), 0.2, atol=0.01)  # timestep level


def test_tasks_get_equal_shares_whatever_their_number_of_modes(tmp_path):
    # place-return with 4 modes, wipe-return with 2 (the source data's shape): each task gets half the
    # rows, then each of its modes an equal share of that half
    place = write_demo_file(tmp_path / "p.hdf5", "place_return", 1, [(f"m{k}", 30) for k in range(4)])
    wipe = write_demo_file(tmp_path / "w.hdf5", "wipe_return", 1, [("left", 30), ("right", 30)], first_id=10)
    sampler = ChunkSampler(read_streams([place, wipe], ["state"]), horizon=3)
    assert sampler.tasks == ["place_return", "wipe_return"]
    episode = sampler.sample(80_000, seed=4)["state"][:, 0].astype(int)
    in_wipe = episode >= 10
    assert in_wipe.mean() == pytest.approx(0.5, abs=0.01)  # task level (uniform groups would give 1/3)
    place_modes = np.bincount(episode[~in_wipe], minlength=4)
    assert np.allclose(place_modes / place_modes.sum(), 0.25, atol=0.01)  # mode level within the task
    wipe_modes = np.bincount(episode[in_wipe] - 10, minlength=2)
    assert np.allclose(wipe_modes / wipe_modes.sum(), 0.5, atol=0.01)


def test_same_seed_same_batch_and_mixed_batches(tmp_path, two_arm_file):
    single = write_demo_file(tmp_path / "single.hdf5", first_id=100)
    collab = ChunkSampler(read_streams([two_arm_file], ["state"]), horizon=4)
    source = ChunkSampler(read_streams([single], ["state"]), horizon=4)
    a, b = collab.sample(64, seed=[3, 7]), collab.sample(64, seed=[3, 7])
    assert all(np.array_equal(a[k], b[k]) for k in a)
    mixed = MixedSampler([(collab, 6), (source, 10)])
    batch = mixed.sample(seed=5)
    assert mixed.batch_size == 16 and batch["actions"].shape == (16, 4, 7)
    assert np.array_equal(batch["source"], [0] * 6 + [1] * 10)
    assert np.all(batch["state"][6:, 0] >= 100) and np.all(batch["state"][:6, 0] < 100)


def test_normalisers_are_z_scores_with_a_std_floor(two_arm_file):
    sampler = ChunkSampler(read_streams([two_arm_file], ["state", "proprio"]), horizon=4)
    norms = normalisers_from(sampler)
    assert set(norms) == {"actions", "state", "proprio"}
    z = norms["actions"].normalise(torch.from_numpy(sampler.actions))
    torch.testing.assert_close(z.mean(0), torch.zeros(7), atol=1e-5, rtol=0)
    torch.testing.assert_close(z.std(0, unbiased=False), torch.ones(7), atol=1e-4, rtol=0)
    torch.testing.assert_close(
        norms["actions"].unnormalise(z), torch.from_numpy(sampler.actions), atol=1e-5, rtol=0
    )
    constant = Normaliser(2).fit(np.ones((10, 2)))
    assert torch.equal(constant.std, torch.full((2,), 1e-2))
    assert set(dict(norms["state"].named_buffers())) == {"mean", "std"}


def test_range_normaliser_maps_training_rows_onto_minus_one_to_one(two_arm_file):
    sampler = ChunkSampler(read_streams([two_arm_file], ["state", "proprio"]), horizon=4)
    norms = normalisers_from(sampler, "range")
    for key in ("state", "proprio"):
        z = norms[key].normalise(torch.from_numpy(sampler.obs[key]).double()).numpy()
        varying = sampler.obs[key].max(0) > sampler.obs[key].min(0) + 0.02
        assert np.all(np.abs(z) <= 1 + 1e-6)
        np.testing.assert_allclose(z.min(0)[varying], -1, atol=1e-6)
        np.testing.assert_allclose(z.max(0)[varying], 1, atol=1e-6)
    # actions stay z-scored whatever the observations' kind (EDM's sigma_data = 1)
    z = norms["actions"].normalise(torch.from_numpy(sampler.actions))
    torch.testing.assert_close(z.std(0, unbiased=False), torch.ones(7), atol=1e-4, rtol=0)
    # a heavy-tailed column (mostly 0, a few far values): the z-score puts its tail at ~10 sigma,
    # the range at 1
    column = np.zeros((100, 1))
    column[:2] = 0.3
    assert Normaliser(1).fit(column).normalise(torch.tensor([[0.3]])).item() > 6
    assert Normaliser(1).fit(column, kind="range").normalise(torch.tensor([[0.3]])).item() == pytest.approx(1)
    with pytest.raises(ValueError, match="minmax"):
        Normaliser(1).fit(column, kind="minmax")


def test_missing_observation_key_names_file_and_key(two_arm_file, tmp_path):
    with pytest.raises(AlterError, match=r"collab.hdf5:data/demo_0/obs has no agent0_depth"):
        read_streams([two_arm_file], ["depth"])
    with pytest.raises(AlterError, match="no such episode file"):
        read_streams([tmp_path / "missing.hdf5"], ["state"])


def test_sampling_a_batch_takes_well_under_a_millisecond_per_row(tmp_path):
    path = write_demo_file(tmp_path / "big.hdf5", episodes=[("m", 400)] * 50, state_dim=80)
    sampler = ChunkSampler(read_streams([path], ["state", "proprio"]), horizon=20)
    start = time.perf_counter()
    for step in range(100):
        sampler.sample(256, seed=step)
    per_batch = (time.perf_counter() - start) / 100
    assert per_batch < 0.02  # measured ~0.15 ms: never the bottleneck of a training step
