"""Decentralised execution of a policy in an env: the episode loop and its worker processes.

Each of the env's N agents calls the shared policy on its OWN observation only (the N observations
go through one batched `policy.act`, whose rows are independent), executes the first
`replan_every` actions of its chunk, then replans, until the env says done or the episode cap.

The loop is `run_episodes`: a group of episodes in lockstep, one env each, with one batched
`policy.act` per replanning round for all their agents; `run_episode` is a group of one. Worker
processes (`worker_pool`) each build their own envs and load the policy once. What runs on it:
evaluation panels (alter.panels), policy-distilled replay (alter.replay), checkpoint selection
(alter.selection).

Env contract (alter.envs): env = make(task, robot=..., obs=(...), image_size=...);
obs_list = env.reset(seed=S, mode=M); obs_list, done, info = env.step(list_of_actions);
env.success(), env.n_agents, env.modes, env.max_steps, env.close(); recording also uses
env.flat_state() and the attributes of alter.data.store.env_metadata.
"""

import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from alter.models.config import EvalConfig

LOG = logging.getLogger("alter")

EnvFactory = Callable[..., Any]
PolicyLoader = Callable[[str], Any]


def noise_seed(panel_seed: int, episode_seed: int) -> int:
    """Seed of the policy's sampler noise in one episode (independent of which worker runs it)."""
    return int(np.random.SeedSequence([panel_seed, episode_seed, 1]).generate_state(1)[0])


@dataclass
class RecordedEpisode:
    """What alter.data.store.EpisodeWriter stores of one rollout (the fields of an expert Episode)."""

    task: str
    mode: int
    mode_name: str
    seed: int
    success: bool = False
    obs: list[list[dict]] = field(default_factory=list)  # [t][agent] -> {key: array}, before actions[t]
    actions: list[np.ndarray] = field(default_factory=list)  # [t] -> (7 * n_agents,) executed
    rewards: list[float] = field(default_factory=list)
    dones: list[bool] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)  # [t] -> MuJoCo state before actions[t]

    @property
    def length(self) -> int:
        return len(self.actions)


def run_episode(
    env: Any,
    policy: Any,
    seed: int,
    mode: str,
    replan_every: int,
    max_steps: int,
    generator: torch.Generator | None,
    record: bool = False,
) -> dict[str, Any]:
    """One receding-horizon episode; every agent acts on its own observation only.

    `run_episodes` on a group of one, with the sampler noise drawn from `generator`. Returns
    {seed, mode, success, length, plans, subgoals, wall_s}; with `record`, also "episode": a
    RecordedEpisode of every step (observation and MuJoCo state before the step, the executed actions
    of all agents, reward, done).
    """
    job = {"index": 0, "seed": seed, "mode": mode}
    (result,) = run_episodes(
        [env], policy, [job], replan_every, max_steps, record=record, generators=[generator]
    )
    del result["index"]
    return result


def run_episodes(
    envs: Sequence[Any],
    policy: Any,
    jobs: Sequence[dict[str, Any]],
    replan_every: int,
    max_steps: int,
    expert_agents: Sequence[int] = (),
    hide_partner: Sequence[int] = (),
    record: bool = False,
    generators: Sequence[torch.Generator | None] | None = None,
) -> list[dict[str, Any]]:
    """A group of episodes in lockstep, one env each, with one batched `policy.act` per replanning round.

    Episode i runs jobs[i] ({index, seed, mode}) in envs[i]: its agents plan on their own
    observations, execute the first `replan_every` actions of their chunks, then replan, until the
    env says done or `max_steps`. Its noise comes from its own generator, generators[i] (by default
    seeded with jobs[i]["noise_seed"]), so it draws the same noise in any group; its agents' rows
    share the call with the other unfinished episodes' rows (`_plan`). Results are
    {index, seed, mode, success, length, plans, subgoals, wall_s} in job order, wall_s measured from
    the group's start; with `record`, also "episode": a RecordedEpisode of every step.

    `expert_agents` (the ceiling diagnostic) hands those agents to the task's scripted expert
    (alter.experts), which acts closed loop every step from the simulator state; the policy plans for
    the other agents only (with no policy agent left, it is not called).

    `hide_partner` (a diagnostic of the two-arm task) shows those policy agents their state, and
    their camera image when they observe one, with the partner's objects absent, as their source
    scene would (`_partner_hidden`).
    """
    start = time.perf_counter()
    if len(envs) < len(jobs):
        raise ValueError(f"{len(jobs)} episodes need as many envs, got {len(envs)}")
    if generators is None:
        generators = [torch.Generator().manual_seed(job["noise_seed"]) for job in jobs]
    live = [
        _RunningEpisode.start(env, job, generator, expert_agents, record)
        for env, job, generator in zip(envs, jobs, generators, strict=False)
    ]
    results = {e.job["index"]: _episode_result(e, start) for e in live if e.over(max_steps)}
    while active := [e for e in live if not e.over(max_steps)]:
        planned = [[a for a in range(e.env.n_agents) if a not in expert_agents] for e in active]
        chunks = _plan(policy, active, planned, hide_partner)
        horizon = chunks.shape[1] if chunks is not None else replan_every
        row = 0
        for e, agents in zip(active, planned, strict=True):
            own = {agent: chunks[row + i] for i, agent in enumerate(agents)}
            row += len(agents)
            e.plans += 1
            for k in range(min(replan_every, horizon)):
                e.step([own[a][k] if a in own else e.expert.arms[a].act() for a in range(e.env.n_agents)])
                if e.over(max_steps):
                    results[e.job["index"]] = _episode_result(e, start)
                    break
    return [results[job["index"]] for job in jobs]


@dataclass(eq=False)
class _RunningEpisode:
    """One episode of a `run_episodes` group: its env, job, noise, scripted partner and progress."""

    env: Any
    job: dict[str, Any]
    generator: torch.Generator | None
    expert: Any
    obs: list[dict[str, Any]] | None  # None: not formed since the last step (`observed`)
    recorded: RecordedEpisode | None
    steps: int = 0
    plans: int = 0
    done: bool = False

    @classmethod
    def start(cls, env: Any, job: dict[str, Any], generator: Any, expert_agents: Sequence[int], record: bool):
        """Reset `env` on the job's (seed, mode), then its scripted partner (if any agents are scripted)."""
        obs = env.reset(seed=job["seed"], mode=job["mode"])
        recorded = None
        if record:
            modes = list(env.modes)
            index = modes.index(job["mode"]) if job["mode"] in modes else int(job["mode"])
            recorded = RecordedEpisode(getattr(env, "task", ""), index, modes[index], int(job["seed"]))
        return cls(env, job, generator, _scripted_partner(env, expert_agents), obs, recorded)

    def over(self, max_steps: int) -> bool:
        return self.done or self.steps >= max_steps

    def observed(self) -> list[dict[str, Any]]:
        """The agents' observations of the current state."""
        if self.obs is None:
            self.obs = self.env.observe()
        return self.obs

    def step(self, actions: list[np.ndarray]) -> None:
        """Execute one action per agent (and record the step, with its observation and state before it).
        Unrecorded, an env that can `advance` leaves its observations unformed until a plan needs
        them (`observed`): a policy reads one step in `replan_every`."""
        if self.recorded is not None:
            self.recorded.obs.append(self.obs)
            self.recorded.states.append(np.asarray(self.env.flat_state()))
        if self.recorded is None and hasattr(self.env, "advance"):
            self.done, info = self.env.advance(actions)
            self.obs = None
        else:
            self.obs, self.done, info = self.env.step(actions)
        self.steps += 1
        if self.recorded is not None:
            self.recorded.actions.append(np.concatenate(actions).astype(np.float32))
            self.recorded.rewards.append(float((info or {}).get("reward", 0.0)))
            self.recorded.dones.append(bool(self.done))


def _plan(
    policy: Any, active: list[_RunningEpisode], planned: list[list[int]], hide_partner: Sequence[int]
) -> np.ndarray | None:
    """Chunks (rows, H, 7) of the `planned` agents of the `active` episodes, in one `policy.act`, rows in
    episode then agent order; None when no agent is the policy's.

    One episode's rows use `act(observations, generator)`; several episodes' use `row_generators`, which
    draws each episode's noise from its own generator as that call would.
    """
    rows = [(e, a) for e, agents in zip(active, planned, strict=True) for a in agents]
    if not rows:
        return None
    observations = [
        _partner_hidden(e.observed()[a], e.env, a) if a in hide_partner else e.observed()[a] for e, a in rows
    ]
    if len(active) == 1:
        return policy.act(observations, generator=active[0].generator)
    generators = [(e.generator, len(agents)) for e, agents in zip(active, planned, strict=True)]
    return policy.act(observations, row_generators=generators)


def _partner_hidden(obs: dict[str, Any], env: Any, agent: int) -> dict[str, Any]:
    """One two-arm agent's observation with its partner's objects absent: its state as
    `observations.hide_partner_objects` writes it and, when it has an image, its camera re-rendered
    at the same state without the partner's objects (`AlterEnv.partner_geoms`); a policy that reads
    `rgb` would otherwise still see them."""
    from alter.envs.observations import hide_partner_objects

    out = {**obs, "state": hide_partner_objects(obs["state"], agent)}
    if "rgb" in obs:
        image = obs["rgb"]
        out["rgb"] = env.render(env.cameras[agent], size=image.shape[0], hide=env.partner_geoms(agent))
    return out


def _scripted_partner(env: Any, expert_agents: Sequence[int]) -> Any:
    """The task's scripted expert, reset on the env's current episode, when some agents are scripted."""
    if not expert_agents:
        return None
    from alter.experts import make_expert

    if max(expert_agents) >= env.n_agents:
        raise ValueError(
            f"expert agents {list(expert_agents)}: the {env.task} env has {env.n_agents} agent(s)"
        )
    expert = make_expert(env)
    expert.reset()
    return expert


def _episode_result(e: _RunningEpisode, start: float) -> dict[str, Any]:
    job = e.job
    success = bool(e.env.success())
    result = {"index": job["index"], "seed": job["seed"], "mode": job["mode"], "success": success,
              "length": e.steps, "plans": e.plans, "subgoals": env_subgoals(e.env),
              "wall_s": time.perf_counter() - start}  # fmt: skip
    if e.recorded is not None:
        e.recorded.success = success
        result["episode"] = e.recorded
    return result


def env_subgoals(env: Any) -> dict[str, Any]:
    """The env's `subgoals()` at the end of an episode (plain JSON types); {} for an env without it."""
    parts = getattr(env, "subgoals", None)
    if parts is None:
        return {}
    return {k: bool(v) if isinstance(v, (bool, np.bool_)) else round(float(v), 4) for k, v in parts().items()}


WORKER: dict[str, Any] = {}


def _make_env(task: str, **kwargs: Any) -> Any:
    """alter.envs.make, imported on first use (robosuite is only loaded where an env is built)."""
    from alter.envs import make

    return make(task, **kwargs)


DEFAULT_ENV_FACTORY: EnvFactory = _make_env


def default_policy_loader() -> PolicyLoader:
    from alter.checkpoints import load_policy

    return load_policy


def device_policy_loader(device: torch.device) -> PolicyLoader | None:
    """The loader of a panel's or a replay's policy on `device`, in this process and in every worker
    (picklable); None on the CPU, where the default loader runs as it always has."""
    if device.type == "cpu":
        return None
    from functools import partial

    from alter.checkpoints import load_policy

    return partial(load_policy, device=device)


def _init_worker(
    make_env: EnvFactory | None,
    load_policy: PolicyLoader | None,
    task: str,
    env_kwargs: dict,
    policy_path: str,
    sampling: EvalConfig,
    threads: int,
    batch_episodes: int = 1,
) -> None:
    torch.set_num_threads(threads)
    make_env = make_env or DEFAULT_ENV_FACTORY
    load_policy = load_policy or default_policy_loader()
    policy = load_policy(policy_path)
    policy.eval_config = sampling
    envs = [make_env(task, **env_kwargs) for _ in range(batch_episodes)]
    WORKER.update(env=envs[0], envs=envs, policy=policy)


def worker_pool(processes: int, init_args: tuple):
    """Spawned worker processes, each with its own env and policy (see _init_worker)."""
    context = multiprocessing.get_context("spawn")
    return context.Pool(processes, initializer=_init_worker, initargs=init_args)


def policy_weights_sha256(policy_path: str | os.PathLike) -> str | None:
    """sha256 of a policy's weights file (DIR/model.safetensors or the file itself); None if absent."""
    from alter.checkpoints import weights_file
    from alter.provenance import file_sha256

    weights = weights_file(policy_path)
    return file_sha256(weights) if weights.exists() else None


def episode_cap(requested: int | None, env_cap: int) -> int:
    """The step cap of a policy's episodes: `requested` (eval.max_steps, or a command's --max-steps),
    never above the env's own cap (env.max_steps, by default alter.envs.scene.EPISODE_CAP); the
    env's cap where none is requested."""
    return min(requested or env_cap, env_cap)


def policy_env_kwargs(model: Any, robot: str, max_steps: int | None = None) -> dict[str, Any]:
    """alter.envs.make arguments for a policy: `state` always, `rgb` (at its image size) when it sees images."""
    kwargs: dict[str, Any] = {
        "robot": robot,
        "obs": ("state", "rgb") if "rgb" in model.obs_keys else ("state",),
    }
    if "rgb" in model.obs_keys:
        kwargs["image_size"] = model.image_size
    if max_steps is not None:
        kwargs["max_steps"] = max_steps
    return kwargs
