"""Decentralised execution of a policy in an env, and evaluation panels.

Each of the env's N agents calls the shared policy on its OWN observation only (the N observations
go through one batched `policy.act`, whose rows are independent), executes the first
`replan_every` actions of its chunk, then replans, until the env says done or the episode cap.

A panel is a fixed list of (env seed, mode) pairs derived from a panel seed, with the modes spread
evenly; it is the same for every method. Episodes of a panel run in `workers` processes, each
building its own env and loading the policy once. The panel's JSON is written atomically at the
end only, so an interrupted evaluation leaves nothing that a rerun could double count.

Env contract (alter.envs): env = make(task, robot=..., obs=(...), image_size=...);
obs_list = env.reset(seed=S, mode=M); obs_list, done, info = env.step(list_of_actions);
env.success(), env.n_agents, env.modes, env.max_steps, env.close().
"""

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from alter.models.config import EvalConfig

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


def run_episode(
    env: Any,
    policy: Any,
    seed: int,
    mode: str,
    replan_every: int,
    max_steps: int,
    generator: torch.Generator,
) -> dict[str, Any]:
    """One receding-horizon episode; every agent acts on its own observation only."""
    start = time.perf_counter()
    observations = env.reset(seed=seed, mode=mode)
    steps, done, plans = 0, False, 0
    while not done and steps < max_steps:
        chunks = policy.act(observations, generator=generator)  # row i from observation i only
        plans += 1
        for k in range(min(replan_every, chunks.shape[1])):
            observations, done, _info = env.step([chunks[agent, k] for agent in range(env.n_agents)])
            steps += 1
            if done or steps >= max_steps:
                break
    return {
        "seed": seed,
        "mode": mode,
        "success": bool(env.success()),
        "length": steps,
        "plans": plans,
        "wall_s": time.perf_counter() - start,
    }


# --- worker processes ------------------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _default_env_factory() -> EnvFactory:
    from alter.envs import make

    return make


def _default_policy_loader() -> PolicyLoader:
    from alter.policy import DiffusionPolicy

    return DiffusionPolicy.from_checkpoint


def _init_worker(
    make_env: EnvFactory | None,
    load_policy: PolicyLoader | None,
    task: str,
    env_kwargs: dict,
    policy_path: str,
    sampling: EvalConfig,
    threads: int,
) -> None:
    torch.set_num_threads(threads)
    make_env = make_env or _default_env_factory()
    load_policy = load_policy or _default_policy_loader()
    policy = load_policy(policy_path)
    policy.eval_config = sampling
    _WORKER.update(env=make_env(task, **env_kwargs), policy=policy)


def _run_panel_episode(job: dict[str, Any]) -> dict[str, Any]:
    generator = torch.Generator().manual_seed(job["noise_seed"])
    result = run_episode(
        _WORKER["env"],
        _WORKER["policy"],
        job["seed"],
        job["mode"],
        job["replan_every"],
        job["max_steps"],
        generator,
    )
    return {"index": job["index"], **result}


def _close_worker() -> None:
    env = _WORKER.pop("env", None)
    if env is not None:
        env.close()


def evaluate_panel(
    policy_path: str | os.PathLike,
    task: str,
    n_episodes: int,
    panel_seed: int,
    out: str | os.PathLike | None = None,
    workers: int = 1,
    sampling: EvalConfig | None = None,
    robot: str = "Kinova3",
    threads_per_worker: int = 1,
    make_env: EnvFactory | None = None,
    load_policy: PolicyLoader | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the panel of (task, n_episodes, panel_seed) and return (and write, if `out`) its JSON.

    `make_env` / `load_policy` default to alter.envs.make and DiffusionPolicy.from_checkpoint; both
    must be picklable (module-level) when workers > 1.
    """
    from tqdm import tqdm

    from alter.errors import AlterError
    from alter.io import write_json_atomic
    from alter.provenance import config_hash, file_sha256, package_versions

    if n_episodes < 1 or workers < 1:
        raise AlterError(f"episodes = {n_episodes}, workers = {workers}: both must be at least 1")
    start = time.perf_counter()
    make_env = make_env or _default_env_factory()
    load_policy_fn = load_policy or _default_policy_loader()
    policy_path = str(policy_path)
    policy = load_policy_fn(policy_path)
    sampling = sampling or policy.eval_config
    model = policy.model_config
    # alter.envs always returns `state` and `proprio`; `rgb` is rendered only when asked for
    env_kwargs = {"robot": robot, "obs": ("state", "rgb") if "rgb" in model.obs_keys else ("state",)}
    if "rgb" in model.obs_keys:
        env_kwargs["image_size"] = model.image_size
    env = make_env(task, **env_kwargs)
    modes, env_cap = list(env.modes), int(env.max_steps)
    max_steps = min(sampling.max_steps or env_cap, env_cap)
    panel = make_panel(n_episodes, panel_seed, modes)
    jobs = [
        {**episode, "noise_seed": noise_seed(panel_seed, episode["seed"]), "replan_every": sampling.replan_every,
         "max_steps": max_steps}
        for episode in panel
    ]  # fmt: skip
    results: list[dict[str, Any]] = []
    bar = tqdm(total=len(jobs), desc=f"evaluate {task}", disable=not progress, dynamic_ncols=True)
    if workers <= 1:
        policy.eval_config = sampling
        torch.set_num_threads(threads_per_worker)
        try:
            for job in jobs:
                generator = torch.Generator().manual_seed(job["noise_seed"])
                result = run_episode(
                    env, policy, job["seed"], job["mode"], sampling.replan_every, max_steps, generator
                )
                results.append({"index": job["index"], **result})
                bar.update(1)
                bar.set_postfix(success=sum(r["success"] for r in results))
        finally:
            env.close()
    else:
        env.close()
        context = multiprocessing.get_context("spawn")
        init_args = (make_env, load_policy, task, env_kwargs, policy_path, sampling, threads_per_worker)
        with context.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=init_args) as pool:
            for result in pool.imap_unordered(_run_panel_episode, jobs):
                results.append(result)
                bar.update(1)
                bar.set_postfix(success=sum(r["success"] for r in results))
    bar.close()
    results.sort(key=lambda r: r["index"])
    successes = sum(r["success"] for r in results)
    weights = Path(policy_path)
    weights = weights / "model.safetensors" if weights.is_dir() else weights
    described = {
        "task": task,
        "episodes": n_episodes,
        "panel_seed": panel_seed,
        "eval": sampling.to_dict() | {"max_steps": max_steps},
        "env": {k: list(v) if isinstance(v, tuple) else v for k, v in env_kwargs.items()},
        "policy": policy.checkpoint_config() if hasattr(policy, "checkpoint_config") else {},
    }
    report = {
        **{k: described[k] for k in ("task", "episodes", "panel_seed", "eval", "env")},
        "policy_path": policy_path,
        "policy_sha256": file_sha256(weights) if weights.exists() else None,
        "successes": successes,
        "success_rate": successes / n_episodes if n_episodes else 0.0,
        "modes": modes,
        "per_episode": results,
        "config_hash": config_hash(described),
        "versions": package_versions(),
        "workers": workers,
        "wall_time_s": time.perf_counter() - start,
    }
    if out is not None:
        write_json_atomic(out, report)
    return report
