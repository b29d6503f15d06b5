"""Decentralised execution of a policy in an env, and evaluation panels.

Each of the env's N agents calls the shared policy on its OWN observation only (the N observations
go through one batched `policy.act`, whose rows are independent), executes the first
`replan_every` actions of its chunk, then replans, until the env says done or the episode cap.

The loop is `run_episodes`: a group of episodes in lockstep, one env each, with one batched
`policy.act` per replanning round for all their agents; `run_episode` is a group of one.

A panel is a fixed list of (env seed, mode) pairs derived from a panel seed, with the modes spread
evenly; it is the same for every method. It runs in fixed groups of `batch_episodes` consecutive
episodes (by default groups of one), in this process or in `workers` processes, each building its
own envs and loading the policy once. The panel's JSON is written atomically at the end only;
finished groups go to a journal beside it (EpisodeJournal), so a killed evaluation reruns only the
groups it had not finished and counts no episode twice.

Policy-distilled replay (paper Sec. V-B, `distill_replay`, what `alter distill` runs): the same loop
with the frozen base in a source task, recording every step's observations and executed actions
(and rewards, dones, MuJoCo states) into an episode file in the layout of the expert demos, so the
same sampler reads both. Slot k of the file runs mode k mod M with env seeds that depend only on
(seed, k, attempt), so the first B episodes of a file are a file of B episodes (nested budgets);
by default a slot retries with the next attempt's seed until the rollout succeeds.

Env contract (alter.envs): env = make(task, robot=..., obs=(...), image_size=...);
obs_list = env.reset(seed=S, mode=M); obs_list, done, info = env.step(list_of_actions);
env.success(), env.n_agents, env.modes, env.max_steps, env.close(); recording also uses
env.flat_state() and the attributes of alter.data.store.env_metadata.
"""

import json
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from alter.io import with_checksum
from alter.logs import progress as progress_bar
from alter.metrics import subgoal_summary
from alter.models.config import EvalConfig
from alter.study import COLLAB_TASK, ROBOT

LOG = logging.getLogger("alter")

EnvFactory = Callable[..., Any]
PolicyLoader = Callable[[str], Any]


def make_panel(n_episodes: int, panel_seed: int, modes: Sequence[str]) -> list[dict[str, Any]]:
    """[{index, seed, mode}]: distinct env seeds from the panel seed, modes spread evenly (i mod M)."""
    rng = np.random.default_rng([panel_seed, 0])
    seeds = rng.choice(2**31 - 1, size=n_episodes, replace=False)
    return [{"index": i, "seed": int(seed), "mode": modes[i % len(modes)]} for i, seed in enumerate(seeds)]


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
    obs: list[dict[str, Any]]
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

    def step(self, actions: list[np.ndarray]) -> None:
        """Execute one action per agent (and record the step, with its observation and state before it)."""
        if self.recorded is not None:
            self.recorded.obs.append(self.obs)
            self.recorded.states.append(np.asarray(self.env.flat_state()))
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
    observations = [_partner_hidden(e.obs[a], e.env, a) if a in hide_partner else e.obs[a] for e, a in rows]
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


# --- worker processes ------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _make_env(task: str, **kwargs: Any) -> Any:
    """alter.envs.make, imported on first use (robosuite is only loaded where an env is built)."""
    from alter.envs import make

    return make(task, **kwargs)


_DEFAULT_ENV_FACTORY: EnvFactory = _make_env


def _default_policy_loader() -> PolicyLoader:
    from alter.checkpoints import load_policy

    return load_policy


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
    make_env = make_env or _DEFAULT_ENV_FACTORY
    load_policy = load_policy or _default_policy_loader()
    policy = load_policy(policy_path)
    policy.eval_config = sampling
    envs = [make_env(task, **env_kwargs) for _ in range(batch_episodes)]
    _WORKER.update(env=envs[0], envs=envs, policy=policy)


def _run_panel_group(jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    first = jobs[0]
    return run_episodes(_WORKER["envs"], _WORKER["policy"], jobs, first["replan_every"], first["max_steps"])


def _worker_pool(processes: int, init_args: tuple):
    """Spawned worker processes, each with its own env and policy (see _init_worker)."""
    context = multiprocessing.get_context("spawn")
    return context.Pool(processes, initializer=_init_worker, initargs=init_args)


def policy_weights_sha256(policy_path: str | os.PathLike) -> str | None:
    """sha256 of a policy's weights file (DIR/model.safetensors or the file itself); None if absent."""
    from alter.checkpoints import weights_file
    from alter.provenance import file_sha256

    weights = weights_file(policy_path)
    return file_sha256(weights) if weights.exists() else None


class EpisodeJournal:
    """Finished episodes of a panel, one JSON line each, in `.{out name}.episodes.jsonl` beside `out`.

    Lines carry the panel's identity (config hash, policy sha256) and a checksum of their content;
    `load` keeps only intact lines of the same panel: a torn last line (a process killed mid-write) or
    a damaged one is dropped, and its episode runs again. With `out` None it does nothing.
    """

    def __init__(self, out: str | os.PathLike | None, identity: dict[str, Any]):
        self.path = None if out is None else Path(out).parent / f".{Path(out).name}.episodes.jsonl"
        self.identity = identity

    def load(self) -> list[dict[str, Any]]:
        if self.path is None or not self.path.exists():
            return []
        kept, seen = [], set()
        for line in self.path.read_text().splitlines():
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue  # torn write
            if not isinstance(entry, dict) or with_checksum(entry) != entry:
                continue  # damaged, or written before lines carried a checksum
            if entry.get("panel") != self.identity:
                continue
            result = entry.get("result", {})
            if result.get("index") not in seen:
                seen.add(result.get("index"))
                kept.append(result)
        return kept

    def append(self, result: dict[str, Any]) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(
                json.dumps(with_checksum({"panel": self.identity, "result": result}), sort_keys=True) + "\n"
            )
            f.flush()
            os.fsync(f.fileno())

    def remove(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)


def evaluate_panel(
    policy_path: str | os.PathLike,
    task: str,
    n_episodes: int,
    panel_seed: int,
    out: str | os.PathLike | None = None,
    workers: int = 1,
    sampling: EvalConfig | None = None,
    robot: str = ROBOT,
    threads_per_worker: int = 1,
    make_env: EnvFactory | None = None,
    load_policy: PolicyLoader | None = None,
    progress: bool = True,
    batch_episodes: int = 1,
    expert_agents: Sequence[int] = (),
    hide_partner: Sequence[int] = (),
) -> dict[str, Any]:
    """Run the panel of (task, n_episodes, panel_seed) and return (and write, if `out`) its JSON.

    `make_env` / `load_policy` default to alter.envs.make and alter.checkpoints.load_policy (any policy
    kind); both must be picklable (module-level) when workers > 1.

    The panel runs in fixed groups of `batch_episodes` K consecutive episodes, each group in lockstep
    with one batched policy call per round (`run_episodes`; K = 1, the default, runs one episode at
    a time): each episode keeps its own noise, but with K > 1 its rows share a batch, so float
    rounding may differ from K = 1; the groups do not depend on `workers`, so neither do the results.
    K > 1 is part of the panel's identity, and a group reaches the journal only once all its
    episodes have finished.

    `expert_agents` gives those agents to the scripted expert instead of the policy (`run_episodes`):
    the ceiling diagnostic of the frozen skills with a perfect partner. Such a panel runs in this
    process, in groups of K, and records the agents in its identity.

    `hide_partner` shows those (policy) agents of the two-arm task their state, and their image if
    they read one, without the partner's objects (`run_episodes`): the diagnostic of the frozen skills
    when nothing new is in view. It runs like `expert_agents` and is recorded the same way.
    """
    from alter.io import write_json_atomic
    from alter.provenance import config_hash, package_versions

    expert_agents, hide_partner = _diagnostic_agents(
        task, n_episodes, workers, batch_episodes, expert_agents, hide_partner
    )
    start = time.perf_counter()
    make_env = make_env or _DEFAULT_ENV_FACTORY
    policy_path = str(policy_path)
    policy = (load_policy or _default_policy_loader())(policy_path)
    sampling = sampling or policy.eval_config
    # alter.envs always returns `state` and `proprio`; `rgb` is rendered only when asked for
    env_kwargs = policy_env_kwargs(policy.model_config, robot)
    env, modes, env_cap = _panel_env(task, env_kwargs, make_env, workers)
    max_steps = episode_cap(sampling.max_steps, env_cap)
    _check_agents(env, task, expert_agents, hide_partner)
    jobs = [
        {**episode, "noise_seed": noise_seed(panel_seed, episode["seed"]), "replan_every": sampling.replan_every,
         "max_steps": max_steps}
        for episode in make_panel(n_episodes, panel_seed, modes)
    ]  # fmt: skip
    described = _panel_identity(
        task, n_episodes, panel_seed, sampling, max_steps, env_kwargs, policy, batch_episodes, expert_agents,
        hide_partner,
    )  # fmt: skip
    panel_hash = config_hash(described)
    policy_sha = policy_weights_sha256(policy_path)
    # finished episodes go to a journal beside `out`, so a killed panel resumes where it stopped and
    # no episode is counted twice; the journal is removed once the report is in place
    journal = EpisodeJournal(out, {"config_hash": panel_hash, "policy_sha256": policy_sha})
    results, groups = _groups_to_run(jobs, journal.load(), batch_episodes)
    resumed = len(results)
    if resumed:
        LOG.info(
            "evaluate %s: resuming with %d of %d episodes from %s", task, resumed, len(jobs), journal.path
        )
    bar = progress_bar(n_episodes, f"evaluate {task}", "episode", initial=resumed, disable=not progress)

    def finished(result: dict[str, Any]) -> None:
        results.append(result)
        journal.append(result)
        bar.set_postfix(success=sum(r["success"] for r in results), refresh=False)
        bar.update(1)

    if groups:
        _run_groups(
            groups, finished, env, policy, workers=workers, make_env=make_env, load_policy=load_policy, task=task,
            env_kwargs=env_kwargs, policy_path=policy_path, sampling=sampling, max_steps=max_steps,
            threads=threads_per_worker, expert_agents=expert_agents, hide_partner=hide_partner,
        )  # fmt: skip
    elif env is not None:
        env.close()
    bar.close()
    results.sort(key=lambda r: r["index"])
    successes = sum(r["success"] for r in results)
    report = {
        "subgoals": subgoal_summary(results),
        **{k: described[k] for k in ("task", "episodes", "panel_seed", "eval", "env")},
        "policy_path": policy_path,
        "policy_sha256": policy_sha,
        "successes": successes,
        "success_rate": successes / n_episodes if n_episodes else 0.0,
        "modes": modes,
        "per_episode": results,
        "config_hash": panel_hash,
        "versions": package_versions(),
        "workers": workers,
        "batch_episodes": batch_episodes,
        "expert_agents": list(expert_agents),
        "hide_partner": list(hide_partner),
        "resumed_episodes": resumed,
        "wall_time_s": time.perf_counter() - start,
    }
    if out is not None:
        write_json_atomic(out, report)
    journal.remove()
    return report


def _diagnostic_agents(
    task: str,
    n_episodes: int,
    workers: int,
    batch_episodes: int,
    expert_agents: Sequence[int],
    hide_partner: Sequence[int],
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """`evaluate_panel`'s options checked (one-line AlterErrors); the agents of `expert_agents` and
    `hide_partner` as sorted tuples of distinct ints."""
    from alter.errors import AlterError

    if n_episodes < 1 or workers < 1 or batch_episodes < 1:
        raise AlterError(
            f"episodes = {n_episodes}, workers = {workers}, batch_episodes = {batch_episodes}: "
            "each must be at least 1"
        )
    expert_agents = tuple(sorted({int(a) for a in expert_agents}))
    if expert_agents and workers > 1:
        raise AlterError(
            f"--expert-agents {list(expert_agents)}: such a panel runs in one process (--workers 1)"
        )
    hide_partner = tuple(sorted({int(a) for a in hide_partner}))
    if hide_partner and workers > 1:
        raise AlterError(
            f"--hide-partner-objects {list(hide_partner)}: such a panel runs in one process (--workers 1)"
        )
    if hide_partner and task != COLLAB_TASK:
        raise AlterError(
            f"--hide-partner-objects {list(hide_partner)}: only the two-arm task (place_wipe) has a partner"
        )
    if set(hide_partner) & set(expert_agents):
        raise AlterError(
            f"--hide-partner-objects {list(hide_partner)} and --expert-agents {list(expert_agents)}: "
            "a scripted arm reads the simulator, not a state; hide objects from policy arms only"
        )
    return expert_agents, hide_partner


def _panel_env(
    task: str, env_kwargs: dict[str, Any], make_env: EnvFactory, workers: int
) -> tuple[Any, list[str], int]:
    """(env, modes, env cap) of a panel: this process's env only where it runs the episodes itself
    (workers <= 1), else None; with workers and the default env factory, the modes and cap of
    alter.envs.scene, which skips robosuite and an env build (~1.2 s before the workers could start)."""
    from alter.envs import scene

    if workers > 1 and make_env is _DEFAULT_ENV_FACTORY and task in scene.TASK_MODES:
        return None, list(scene.TASK_MODES[task]), scene.EPISODE_CAP
    env = make_env(task, **env_kwargs)
    modes, env_cap = list(env.modes), int(env.max_steps)
    if workers > 1:
        env.close()
        env = None
    return env, modes, env_cap


def _check_agents(env: Any, task: str, expert_agents: Sequence[int], hide_partner: Sequence[int]) -> None:
    """An AlterError (closing `env`) when an agent of `expert_agents` or `hide_partner` is not the task's."""
    from alter.errors import AlterError

    for option, agents in (("--expert-agents", expert_agents), ("--hide-partner-objects", hide_partner)):
        bad = [a for a in agents if not 0 <= int(a) < (env.n_agents if env is not None else 1)]
        if bad:
            if env is not None:
                env.close()
            raise AlterError(
                f"{option} {bad}: the {task} task has agents 0..{env.n_agents - 1 if env else 0}"
            )


def _panel_identity(
    task: str,
    n_episodes: int,
    panel_seed: int,
    sampling: EvalConfig,
    max_steps: int,
    env_kwargs: dict[str, Any],
    policy: Any,
    batch_episodes: int,
    expert_agents: Sequence[int],
    hide_partner: Sequence[int],
) -> dict[str, Any]:
    """What makes two panels the same (its config hash is the panel's `config_hash`): task, episodes,
    panel seed, eval settings, env kwargs, the policy's checkpoint config, and K, the expert agents
    and the hidden agents where they are not the defaults."""
    described = {
        "task": task,
        "episodes": n_episodes,
        "panel_seed": panel_seed,
        "eval": sampling.to_dict() | {"max_steps": max_steps},
        "env": {k: list(v) if isinstance(v, tuple) else v for k, v in env_kwargs.items()},
        "policy": policy.checkpoint_config() if hasattr(policy, "checkpoint_config") else {},
    }
    if batch_episodes > 1:  # K = 1 keeps the identity (and hash) panels had before K existed
        described["batch_episodes"] = batch_episodes
    if expert_agents:
        described["expert_agents"] = list(expert_agents)
    if hide_partner:
        described["hide_partner"] = list(hide_partner)
    return described


def _groups_to_run(
    jobs: list[dict[str, Any]], journalled: list[dict[str, Any]], batch_episodes: int
) -> tuple[list[dict[str, Any]], list[list[dict[str, Any]]]]:
    """(results kept from the journal, groups of jobs left to run): the panel's fixed groups of
    `batch_episodes` consecutive jobs, a group kept whole only when all its episodes are journalled."""
    groups = [jobs[i : i + batch_episodes] for i in range(0, len(jobs), batch_episodes)]
    done = {r["index"] for r in journalled}
    groups = [g for g in groups if not all(job["index"] in done for job in g)]
    rerun = {job["index"] for g in groups for job in g}
    indices = {job["index"] for job in jobs}
    return [r for r in journalled if r["index"] in indices and r["index"] not in rerun], groups


def _run_groups(
    groups: list[list[dict[str, Any]]],
    finished: Callable[[dict[str, Any]], None],
    env: Any,
    policy: Any,
    *,
    workers: int,
    make_env: EnvFactory,
    load_policy: PolicyLoader | None,
    task: str,
    env_kwargs: dict[str, Any],
    policy_path: str,
    sampling: EvalConfig,
    max_steps: int,
    threads: int,
    expert_agents: Sequence[int],
    hide_partner: Sequence[int],
) -> None:
    """Run a panel's groups (`run_episodes`), calling `finished` on each episode's result once its group
    has ended: with workers <= 1 in this process, with its `env` and `policy`, and closing every env;
    else in a pool of `workers` processes (`_init_worker`), groups in any order.

    Each process holds one env per episode of the largest group: a panel smaller than K (or the last
    groups of a resumed one) builds no env it would not use (with images, each holds a renderer).
    """
    n_envs = max(len(group) for group in groups)
    if workers > 1:
        init_args = (make_env, load_policy, task, env_kwargs, policy_path, sampling, threads, n_envs)
        with _worker_pool(min(workers, len(groups)), init_args) as pool:
            for group_results in pool.imap_unordered(_run_panel_group, groups):
                for result in group_results:
                    finished(result)
        return
    policy.eval_config = sampling
    torch.set_num_threads(threads)
    envs = [env] + [make_env(task, **env_kwargs) for _ in range(n_envs - 1)]
    try:
        for group in groups:
            for result in run_episodes(
                envs, policy, group, sampling.replan_every, max_steps, expert_agents=expert_agents,
                hide_partner=hide_partner,
            ):  # fmt: skip
                finished(result)
    finally:
        for e in envs:
            e.close()


# --- policy-distilled replay ------------------------------------------------------------------

DISTILL_MAX_ATTEMPTS = 20  # per episode slot, before distillation gives up


def replay_seed(seed: int, index: int, attempt: int = 0) -> int:
    """Env seed of attempt `attempt` at replay slot `index`: slot k never depends on how many follow."""
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0])


def _distill_slot(env: Any, policy: Any, job: dict[str, Any]) -> dict[str, Any]:
    """Roll out slot job["index"] until a success (or once, keep_failed); the kept episode + outcomes."""
    outcomes = []
    for attempt in range(job["max_attempts"]):
        env_seed = replay_seed(job["seed"], job["index"], attempt)
        generator = torch.Generator().manual_seed(noise_seed(job["seed"], env_seed))
        result = run_episode(
            env, policy, env_seed, job["mode"], job["replan_every"], job["max_steps"], generator, record=True
        )
        outcomes.append(result["success"])
        last_try = attempt == job["max_attempts"] - 1
        if result["success"] or job["keep_failed"] or (last_try and job.get("fallback_failed")):
            return {
                "index": job["index"],
                "mode": job["mode"],
                "outcomes": outcomes,
                "episode": result["episode"],
            }
    return {"index": job["index"], "mode": job["mode"], "outcomes": outcomes, "episode": None}


def _run_distill_slot(job: dict[str, Any]) -> dict[str, Any]:
    return _distill_slot(_WORKER["env"], _WORKER["policy"], job)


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


def distill_replay(
    policy_path: str | os.PathLike,
    task: str,
    episodes: int,
    seed: int,
    out: str | os.PathLike,
    keep_failed: bool = False,
    workers: int = 1,
    max_attempts: int = DISTILL_MAX_ATTEMPTS,
    fallback_failed: bool = False,
    robot: str = ROBOT,
    max_steps: int | None = None,
    threads_per_worker: int = 1,
    make_env: EnvFactory | None = None,
    load_policy: PolicyLoader | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Policy-distilled replay D_S: `episodes` rollouts of the frozen policy in `task` -> episode file.

    Slot k runs mode k mod M. By default only successful rollouts are kept: a slot retries with the
    seeds of attempts 1, 2, ... and the run fails (writing nothing) when a slot fails `max_attempts`
    times, or, with fallback_failed, keeps that slot's last (failed) rollout and counts it in
    "kept_failed" (the replay loss only needs states the base visits). With keep_failed, every slot
    keeps its first rollout, success or not (flag in the demo attrs). The file attrs and the returned
    summary hold the rollout success rate (all attempts).
    """
    from alter.data.store import EpisodeWriter, env_metadata
    from alter.errors import AlterError

    if episodes < 1 or workers < 1 or max_attempts < 1:
        raise AlterError(
            f"episodes = {episodes}, workers = {workers}, max_attempts = {max_attempts}: all must be >= 1"
        )
    make_env = make_env or _DEFAULT_ENV_FACTORY
    load_policy_fn = load_policy or _default_policy_loader()
    policy_path = str(policy_path)
    policy = load_policy_fn(policy_path)
    sampling = policy.eval_config
    env_kwargs = policy_env_kwargs(policy.model_config, robot, max_steps)
    env = make_env(task, **env_kwargs)
    modes, env_cap = list(env.modes), int(env.max_steps)
    cap = episode_cap(sampling.max_steps, env_cap)
    meta = env_metadata(env)
    jobs = [
        {"index": k, "mode": modes[k % len(modes)], "seed": seed, "max_attempts": max_attempts,
         "keep_failed": keep_failed, "fallback_failed": fallback_failed,
         "replan_every": sampling.replan_every, "max_steps": cap}
        for k in range(episodes)
    ]  # fmt: skip
    extra = {
        "seed": seed,
        "episodes": episodes,
        "source": "policy-distilled replay (alter distill)",
        "policy_path": policy_path,
        "policy_sha256": policy_weights_sha256(policy_path),
        "policy_kind": getattr(policy, "kind", "base"),
        "keep_failed": bool(keep_failed),
        "fallback_failed": bool(fallback_failed),
        "eval": sampling.to_dict() | {"max_steps": cap},
    }
    per_mode = {m: {"attempts": 0, "successes": 0, "kept": 0, "kept_failed": 0} for m in modes}
    bar = progress_bar(episodes, f"distill {task}", "episode", disable=not progress)

    def record(result: dict[str, Any], writer: EpisodeWriter) -> None:
        stats = per_mode[result["mode"]]
        stats["attempts"] += len(result["outcomes"])
        stats["successes"] += sum(result["outcomes"])
        if result["episode"] is None:
            tried = sum(s["attempts"] for s in per_mode.values())
            won = sum(s["successes"] for s in per_mode.values())
            raise AlterError(
                f"{out}: the policy failed {max_attempts} rollouts in a row at replay slot {result['index']} "
                f"(mode {result['mode']}; {won}/{tried} successes so far); raise --max-attempts, pass "
                "--keep-failed or --fallback-failed, or train a better base policy"
            )
        writer.add(result["episode"])
        stats["kept"] += 1
        stats["kept_failed"] += int(not result["episode"].success)
        bar.set_postfix(attempts=sum(s["attempts"] for s in per_mode.values()), refresh=False)
        bar.update(1)

    start = time.perf_counter()
    with EpisodeWriter(out, meta, extra) as writer:
        init_args = (make_env, load_policy, task, env_kwargs, policy_path, sampling, threads_per_worker)
        _replay_slots(jobs, lambda result: record(result, writer), env, policy, workers, threads_per_worker,
                      init_args)  # fmt: skip
        summary = _replay_summary(task, episodes, per_mode, time.perf_counter() - start)
        writer.extra.update(
            {"attempts": summary["attempts"], "successes": summary["successes"],
             "success_rate": summary["success_rate"], "rollout_stats": summary["per_mode"]}
        )  # fmt: skip
    bar.close()
    return summary


def _replay_slots(
    jobs: list[dict[str, Any]],
    each: Callable[[dict[str, Any]], None],
    env: Any,
    policy: Any,
    workers: int,
    threads: int,
    init_args: tuple,
) -> None:
    """Run the replay slots (`_distill_slot`), calling `each` on their results in slot order: with
    workers <= 1 in this process, with its `env` and `policy` (and `threads` torch threads); else in a
    pool of `workers` processes (`_init_worker` with `init_args`). `env` is closed either way."""
    if workers <= 1:
        torch.set_num_threads(threads)
        try:
            for job in jobs:
                each(_distill_slot(env, policy, job))
        finally:
            env.close()
        return
    env.close()
    with _worker_pool(min(workers, len(jobs)), init_args) as pool:
        for result in pool.imap(_run_distill_slot, jobs):  # in slot order
            each(result)


def _replay_summary(
    task: str, episodes: int, per_mode: dict[str, dict[str, int]], wall_s: float
) -> dict[str, Any]:
    """`distill_replay`'s summary: attempts, successes and the rollout success rate, in all and per mode."""
    attempts = sum(s["attempts"] for s in per_mode.values())
    successes = sum(s["successes"] for s in per_mode.values())
    return {
        "task": task,
        "episodes": episodes,
        "attempts": attempts,
        "successes": successes,
        "success_rate": successes / attempts,
        "kept_failed": sum(s["kept_failed"] for s in per_mode.values()),
        "per_mode": {
            m: s | {"success_rate": s["successes"] / s["attempts"] if s["attempts"] else None}
            for m, s in per_mode.items()
        },
        "wall_time_s": wall_s,
    }


# --- checkpoint selection ---------------------------------------------------------------------


def select_checkpoint(
    run_dir: str | os.PathLike,
    episodes: int,
    panel_seed: int,
    out: str | os.PathLike | None = None,
    task: str = COLLAB_TASK,
    workers: int = 1,
    sampling: EvalConfig | None = None,
    robot: str = ROBOT,
    make_env: EnvFactory | None = None,
    load_policy: PolicyLoader | None = None,
    progress: bool = True,
    batch_episodes: int = 1,
) -> dict[str, Any]:
    """Evaluate every EMA checkpoint RUN/checkpoints/ema_*.safetensors on one panel of `task` and
    choose the highest success rate (ties: the later step). Returns (and writes, if `out`) the JSON."""
    from alter.errors import AlterError
    from alter.io import write_json_atomic
    from alter.provenance import package_versions

    start = time.perf_counter()
    checkpoints = sorted(Path(run_dir, "checkpoints").glob("ema_*.safetensors"))
    if not checkpoints:
        raise AlterError(
            f"{run_dir}: no checkpoints/ema_*.safetensors; run `alter adapt --out {run_dir}` first"
        )
    results = []
    for path in checkpoints:
        step = int(path.stem.split("_")[-1])
        report = evaluate_panel(
            path, task, episodes, panel_seed, workers=workers, sampling=sampling, robot=robot,
            make_env=make_env, load_policy=load_policy, progress=progress, batch_episodes=batch_episodes,
        )  # fmt: skip
        results.append(
            {"step": step, "path": str(path), "sha256": report["policy_sha256"], "successes": report["successes"],
             "success_rate": report["success_rate"], "subgoals": report["subgoals"],
             "per_episode": [{k: e[k] for k in ("index", "seed", "mode", "success", "length")}
                             for e in report["per_episode"]]}
        )  # fmt: skip
    chosen = max(results, key=lambda r: (r["success_rate"], r["step"]))
    selection = {
        "run": str(run_dir),
        "task": task,
        "episodes": episodes,
        "panel_seed": panel_seed,
        "batch_episodes": batch_episodes,
        "eval": report["eval"],
        "checkpoints": results,
        "chosen": {k: chosen[k] for k in ("step", "path", "sha256", "successes", "success_rate")},
        "rule": "highest success rate on the selection panel; ties go to the later step",
        "versions": package_versions(),
        "wall_time_s": time.perf_counter() - start,
    }
    if out is not None:
        write_json_atomic(out, selection)
    return selection
