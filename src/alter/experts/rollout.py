"""Roll out one scripted-expert episode and collect what the episode store records."""

from dataclasses import dataclass, field

import numpy as np

from alter.experts.scripts import make_expert


@dataclass
class Episode:
    task: str
    mode: int
    mode_name: str
    seed: int
    success: bool
    obs: list[list[dict]] = field(default_factory=list)  # [t][agent] -> {key: array}
    actions: list[np.ndarray] = field(default_factory=list)  # [t] -> (7 * n_agents,)
    rewards: list[float] = field(default_factory=list)
    dones: list[bool] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)  # [t] -> flattened MuJoCo state before action t

    @property
    def length(self) -> int:
        return len(self.actions)


def run_episode(env, seed: int, mode: int | None = None, record: bool = True, expert=None) -> Episode:
    """One expert episode; obs[t] and states[t] are what the agents saw before actions[t]."""
    expert = expert or make_expert(env)
    obs = env.reset(seed=seed, mode=mode)
    expert.reset()
    ep = Episode(task=env.task, mode=env.mode, mode_name=env.mode_name, seed=env.seed, success=False)
    done = False
    while not done:
        actions = expert.act()
        if record:
            ep.obs.append(obs)
            ep.states.append(env.flat_state())
        obs, done, info = env.step(actions)
        if record:
            ep.actions.append(np.concatenate(actions).astype(np.float32))
            ep.rewards.append(info["reward"])
            ep.dones.append(done)
        else:
            ep.actions.append(None)
        if expert.done and not done:
            # the script has finished but the task has not: stop instead of idling to the cap
            break
    ep.success = env.success()
    return ep


def episode_seed(seed: int, index: int, attempt: int = 0) -> int:
    """Seed of attempt `attempt` at episode slot `index`: slot k never depends on how many slots follow,
    so the first 20 episodes of a 60-episode file equal a 20-episode file (nested budgets)."""
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1)[0])


def evaluate_expert(env, episodes: int, seed: int = 0) -> dict:
    """Expert success rate and mean length per mode over `episodes` episodes (modes round robin)."""
    per_mode = {m: {"episodes": 0, "successes": 0, "lengths": []} for m in env.modes}
    expert = make_expert(env)
    for index in range(episodes):
        ep = run_episode(env, episode_seed(seed, index), index % len(env.modes), record=False, expert=expert)
        stats = per_mode[ep.mode_name]
        stats["episodes"] += 1
        stats["successes"] += int(ep.success)
        stats["lengths"].append(ep.length)
    out = {}
    for mode, s in per_mode.items():
        out[mode] = {
            "episodes": s["episodes"],
            "successes": s["successes"],
            "success_rate": s["successes"] / max(s["episodes"], 1),
            "mean_length": float(np.mean(s["lengths"])) if s["lengths"] else None,
        }
    total = sum(s["episodes"] for s in per_mode.values())
    out["all"] = {
        "episodes": total,
        "successes": sum(s["successes"] for s in per_mode.values()),
        "success_rate": sum(s["successes"] for s in per_mode.values()) / max(total, 1),
        "mean_length": float(np.mean([x for s in per_mode.values() for x in s["lengths"]]))
        if total
        else None,
    }
    return out
