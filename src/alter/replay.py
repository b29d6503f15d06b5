"""Policy-distilled replay (paper Sec. V-B, what `alter distill` runs): rollouts of the frozen base in
a source task through alter.rollout's episode loop, recording every step's observations and executed
actions (and rewards, dones, MuJoCo states) into an episode file in the layout of the expert demos, so
the same sampler reads both. Slot k of the file runs mode k mod M with env seeds that depend only on
(seed, k, attempt), so the first B episodes of a file are a file of B episodes (nested budgets); by
default a slot retries with the next attempt's seed until the rollout succeeds.
"""

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from alter.logs import progress as progress_bar
from alter.models.config import EvalConfig
from alter.rollout import (
    DEFAULT_ENV_FACTORY,
    WORKER,
    EnvFactory,
    PolicyLoader,
    default_policy_loader,
    episode_cap,
    noise_seed,
    policy_env_kwargs,
    policy_weights_sha256,
    run_episode,
    worker_pool,
)
from alter.study import ROBOT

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
    return _distill_slot(WORKER["env"], WORKER["policy"], job)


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
    make_env = make_env or DEFAULT_ENV_FACTORY
    load_policy_fn = load_policy or default_policy_loader()
    policy_path = str(policy_path)
    policy = load_policy_fn(policy_path)
    sampling = policy.eval_config
    env_kwargs = policy_env_kwargs(policy.model_config, robot, max_steps)
    env = make_env(task, **env_kwargs)
    modes, env_cap = list(env.modes), int(env.max_steps)
    cap = episode_cap(sampling.max_steps, env_cap)
    meta = env_metadata(env)
    jobs = _slot_jobs(episodes, modes, seed, max_attempts, keep_failed, fallback_failed, sampling, cap)
    extra = _replay_attrs(seed, episodes, policy_path, policy, keep_failed, fallback_failed, sampling, cap)
    per_mode = {m: {"attempts": 0, "successes": 0, "kept": 0, "kept_failed": 0} for m in modes}
    bar = progress_bar(episodes, f"distill {task}", "episode", disable=not progress)
    record = _slot_recorder(per_mode, bar, out, max_attempts)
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


def _slot_jobs(
    episodes: int,
    modes: list[str],
    seed: int,
    max_attempts: int,
    keep_failed: bool,
    fallback_failed: bool,
    sampling: EvalConfig,
    cap: int,
) -> list[dict[str, Any]]:
    """The replay's slots (`_distill_slot`'s jobs): slot k runs mode k mod M."""
    return [
        {"index": k, "mode": modes[k % len(modes)], "seed": seed, "max_attempts": max_attempts,
         "keep_failed": keep_failed, "fallback_failed": fallback_failed,
         "replan_every": sampling.replan_every, "max_steps": cap}
        for k in range(episodes)
    ]  # fmt: skip


def _replay_attrs(
    seed: int,
    episodes: int,
    policy_path: str,
    policy: Any,
    keep_failed: bool,
    fallback_failed: bool,
    sampling: EvalConfig,
    cap: int,
) -> dict[str, Any]:
    """The replay file's attrs beside the env's metadata: its seed, size, policy and settings."""
    return {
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


def _slot_recorder(
    per_mode: dict[str, dict[str, int]], bar: Any, out: str | os.PathLike, max_attempts: int
) -> Callable[[dict[str, Any], Any], None]:
    """`record(result, writer)`: count a slot's attempts per mode and write its kept episode; an
    AlterError when the slot kept none."""
    from alter.data.store import EpisodeWriter
    from alter.errors import AlterError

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

    return record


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
    with worker_pool(min(workers, len(jobs)), init_args) as pool:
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
