"""Evaluation panels: a policy on a fixed, seeded list of episodes of one task, the same for every method.

A panel is a list of (env seed, mode) pairs derived from a panel seed, with the modes spread evenly
(`make_panel`). It runs in fixed groups of `batch_episodes` consecutive episodes (by default groups
of one) through alter.rollout.run_episodes, in this process or in `workers` processes, each building
its own envs and loading the policy once. The panel's JSON is written atomically at the end only;
finished groups go to a journal beside it (EpisodeJournal), so a killed evaluation reruns only the
groups it had not finished and counts no episode twice.
"""

import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from alter.io import with_checksum, write_json_atomic
from alter.logs import progress as progress_bar
from alter.metrics import subgoal_summary
from alter.models.config import EvalConfig
from alter.rollout import (
    DEFAULT_ENV_FACTORY,
    LOG,
    WORKER,
    EnvFactory,
    PolicyLoader,
    default_policy_loader,
    episode_cap,
    noise_seed,
    policy_env_kwargs,
    policy_weights_sha256,
    run_episodes,
    worker_pool,
)
from alter.study import COLLAB_TASK, ROBOT


def make_panel(n_episodes: int, panel_seed: int, modes: Sequence[str]) -> list[dict[str, Any]]:
    """[{index, seed, mode}]: distinct env seeds from the panel seed, modes spread evenly (i mod M)."""
    rng = np.random.default_rng([panel_seed, 0])
    seeds = rng.choice(2**31 - 1, size=n_episodes, replace=False)
    return [{"index": i, "seed": int(seed), "mode": modes[i % len(modes)]} for i, seed in enumerate(seeds)]


def _run_panel_group(jobs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    first = jobs[0]
    return run_episodes(WORKER["envs"], WORKER["policy"], jobs, first["replan_every"], first["max_steps"])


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
    from alter.provenance import config_hash

    expert_agents, hide_partner = _diagnostic_agents(
        task, n_episodes, workers, batch_episodes, expert_agents, hide_partner
    )
    start = time.perf_counter()
    make_env = make_env or DEFAULT_ENV_FACTORY
    policy_path = str(policy_path)
    policy = (load_policy or default_policy_loader())(policy_path)
    sampling = sampling or policy.eval_config
    # alter.envs always returns `state` and `proprio`; `rgb` is rendered only when asked for
    env_kwargs = policy_env_kwargs(policy.model_config, robot)
    env, modes, env_cap = _panel_env(task, env_kwargs, make_env, workers)
    max_steps = episode_cap(sampling.max_steps, env_cap)
    _check_agents(env, task, expert_agents, hide_partner)
    jobs = _panel_jobs(n_episodes, panel_seed, modes, sampling, max_steps)
    described = _panel_identity(
        task, n_episodes, panel_seed, sampling, max_steps, env_kwargs, policy, batch_episodes, expert_agents,
        hide_partner,
    )  # fmt: skip
    panel_hash = config_hash(described)
    policy_sha = policy_weights_sha256(policy_path)
    journal, results, groups = _resume_from_journal(out, panel_hash, policy_sha, jobs, batch_episodes, task)
    resumed = len(results)
    bar = progress_bar(n_episodes, f"evaluate {task}", "episode", initial=resumed, disable=not progress)
    finished = _episode_recorder(results, journal, bar)
    if groups:
        _run_groups(
            groups, finished, env, policy, workers=workers, make_env=make_env, load_policy=load_policy, task=task,
            env_kwargs=env_kwargs, policy_path=policy_path, sampling=sampling, max_steps=max_steps,
            threads=threads_per_worker, expert_agents=expert_agents, hide_partner=hide_partner,
        )  # fmt: skip
    elif env is not None:
        env.close()
    bar.close()
    report = _panel_report(
        described, results, modes, n_episodes, policy_path, policy_sha, panel_hash, workers, batch_episodes,
        expert_agents, hide_partner, resumed, start,
    )  # fmt: skip
    if out is not None:
        write_json_atomic(out, report)
    journal.remove()
    return report


def _panel_jobs(
    n_episodes: int, panel_seed: int, modes: Sequence[str], sampling: EvalConfig, max_steps: int
) -> list[dict[str, Any]]:
    """The panel's episodes (`make_panel`), each with its noise seed, replanning interval and cap."""
    return [
        {**episode, "noise_seed": noise_seed(panel_seed, episode["seed"]), "replan_every": sampling.replan_every,
         "max_steps": max_steps}
        for episode in make_panel(n_episodes, panel_seed, modes)
    ]  # fmt: skip


def _resume_from_journal(
    out: str | os.PathLike | None,
    panel_hash: str,
    policy_sha: str,
    jobs: list[dict[str, Any]],
    batch_episodes: int,
    task: str,
) -> tuple[EpisodeJournal, list[dict[str, Any]], list[list[dict[str, Any]]]]:
    """(the panel's journal, results kept from it, groups of jobs left to run) (`_groups_to_run`),
    logged when the panel resumes."""
    # finished episodes go to a journal beside `out`, so a killed panel resumes where it stopped and
    # no episode is counted twice; the journal is removed once the report is in place
    journal = EpisodeJournal(out, {"config_hash": panel_hash, "policy_sha256": policy_sha})
    results, groups = _groups_to_run(jobs, journal.load(), batch_episodes)
    resumed = len(results)
    if resumed:
        LOG.info(
            "evaluate %s: resuming with %d of %d episodes from %s", task, resumed, len(jobs), journal.path
        )
    return journal, results, groups


def _episode_recorder(
    results: list[dict[str, Any]], journal: EpisodeJournal, bar: Any
) -> Callable[[dict[str, Any]], None]:
    """The `finished` of `_run_groups`: keep an episode's result, journal it, count it on the progress bar."""

    def finished(result: dict[str, Any]) -> None:
        results.append(result)
        journal.append(result)
        bar.set_postfix(success=sum(r["success"] for r in results), refresh=False)
        bar.update(1)

    return finished


def _panel_report(
    described: dict[str, Any],
    results: list[dict[str, Any]],
    modes: list[str],
    n_episodes: int,
    policy_path: str,
    policy_sha: str,
    panel_hash: str,
    workers: int,
    batch_episodes: int,
    expert_agents: Sequence[int],
    hide_partner: Sequence[int],
    resumed: int,
    start: float,
) -> dict[str, Any]:
    """The panel's JSON: its identity, successes, sub-goals and episodes (sorted), how it ran and its
    wall time since `start`."""
    from alter.provenance import package_versions

    results.sort(key=lambda r: r["index"])
    successes = sum(r["success"] for r in results)
    return {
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

    if workers > 1 and make_env is DEFAULT_ENV_FACTORY and task in scene.TASK_MODES:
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
        with worker_pool(min(workers, len(groups)), init_args) as pool:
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
