"""Export an episode file in the layout robomimic 0.3.0 reads with its defaults.

robomimic's `SequenceDataset` reads `data/demo_K/next_obs/<key>` unless told `load_next_obs=False`,
and its env helpers need `"type"` in `data.attrs["env_args"]`. The pipeline's own files hold neither
(their readers never need a next observation, and a copy would grow every file by half), so
`alter export robomimic` writes a robomimic file from one of them:

    data            attrs: total, env_args = {"env_name": task, "type": 1 (robosuite), "env_kwargs": ...}
    └── demo_K      attrs: num_samples
        ├── obs/<key>, next_obs/<key>   next_obs row t = obs row t + 1; the last row repeats (not recorded)
        ├── actions, rewards, dones, states

With `agent`, only that agent's observation keys (agentK_state, agentK_proprio, agentK_rgb) and its 7
action columns (7K:7K + 7) are kept: one robot's view, as each robot acts on its own camera. Every
source demo is read through alter.data.store, its checksums verified; the output is written under a
temporary name and renamed into place, so a failed export leaves nothing behind.
"""

import json
import os
from pathlib import Path

import h5py
import numpy as np

from alter.data import store
from alter.errors import AlterError
from alter.io import atomic_path

ROBOSUITE_ENV_TYPE = 1  # robomimic.envs.env_base.EnvType.ROBOSUITE_TYPE
ACTION_DIM = 7


def next_observation(values: np.ndarray) -> np.ndarray:
    """Row t + 1 for every row t of an episode's observations; the last row repeated."""
    return np.concatenate([values[1:], values[-1:]], axis=0)


def _agent_view(demo: dict, agent: int | None, n_agents: int, path) -> tuple[dict, np.ndarray]:
    if agent is None:
        return demo["obs"], demo["actions"]
    if not 0 <= agent < n_agents:
        raise AlterError(f"{path}: --agent {agent}: the file holds agents 0..{n_agents - 1}")
    prefix = f"agent{agent}_"
    obs = {key: values for key, values in demo["obs"].items() if key.startswith(prefix)}
    return obs, demo["actions"][:, ACTION_DIM * agent : ACTION_DIM * (agent + 1)]


def export_robomimic(source: str | os.PathLike, out: str | os.PathLike, agent: int | None = None) -> dict:
    """Write `source`'s demos to `out` for robomimic; returns a summary (demos, samples, obs keys)."""
    meta = store.validate(source, deep=False)
    count = len(store.list_demos(source))
    if not count:
        raise AlterError(f"{source}: no demos to export")
    total, keys = 0, None
    with atomic_path(out) as tmp, h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        for index, demo in enumerate(store.iter_demos(source)):  # one open file, each demo verified
            obs, actions = _agent_view(demo, agent, meta["n_agents"], source)
            keys = sorted(obs)
            group = data.create_group(f"demo_{index}")
            length = int(demo["attrs"]["length"])
            group.attrs["num_samples"] = length
            for key in keys:
                group.create_dataset(f"obs/{key}", data=obs[key])
                group.create_dataset(f"next_obs/{key}", data=next_observation(obs[key]))
            group.create_dataset("actions", data=actions)
            for key in ("rewards", "dones", "states"):
                group.create_dataset(key, data=demo[key])
            total += length
        env_kwargs = {k: v for k, v in meta.items() if not k.startswith("_")}
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(
            {"env_name": meta["task"], "type": ROBOSUITE_ENV_TYPE, "env_kwargs": env_kwargs},
            sort_keys=True,
            default=str,
        )
        f.attrs["source"] = Path(source).name
        f.attrs["agent"] = -1 if agent is None else agent
    return {"demos": count, "samples": total, "obs_keys": keys, "agent": agent, "out": str(out)}
