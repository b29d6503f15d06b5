"""Roll out scripted-expert episodes and collect what the episode store records: one episode
(`run_episode`), a demo file (`record_demos`), an expert's success rates (`evaluate_expert`)."""

from dataclasses import dataclass, field

import numpy as np

from alter.envs import scene
from alter.experts.motion import CLOSE, OPEN, ArmScript
from alter.experts.scripts import SPONGE_CLEAR, make_expert
from alter.study import COLLAB_TASK, DEMO_MAX_ATTEMPTS


class CoordinationTimer:
    """How the two arms of a TwoArmPlaceWipe episode waited for each other, read from the scene.

    - `wiped_at_park`: dirt coverage on the step the tray first rests on its waiting pad (NaN if never);
    - `hold_steps`: steps from then until the tray first leaves that pad again, i.e. is lifted more than
      LEFT_PAD above its rest height or moved off the pad (robot 0's hold);
    - `wait_steps`: steps robot 1 held the sponge lifted (ready) while the tray still covered the dirt,
      up to the tray first clearing it (robot 1's wait).
    Pure functions of the simulator state after each step, so they apply to any episode, scripted or not.
    """

    FIELDS = ("wiped_at_park", "hold_steps", "wait_steps")
    LEFT_PAD = 0.015  # m: a tray held a few mm above its pad is still holding there

    def __init__(self):
        self.wiped_at_park = float("nan")
        self.hold_steps = 0
        self.wait_steps = 0
        self._parked = self._left_pad = self._cleared = False

    def update(self, raw) -> None:
        """Call after every env step with the robosuite-level env."""
        tray = raw.tray_pos()
        if not self._cleared:
            if scene.tray_clear_of_dirt(tray):
                self._cleared = True
            elif raw.sponge_pos()[2] > scene.SPONGE_REST_Z + SPONGE_CLEAR:
                self.wait_steps += 1
        pad = scene.table_point(scene.DEST_PAD_OFFSETS[raw.target_pad])
        on_pad = scene.tray_on(tray, pad, scene.DEST_PAD_HALF)
        if not self._parked and on_pad:
            self._parked = True
            self.wiped_at_park = float(raw.coverage())
        elif self._parked and not self._left_pad:
            near = (
                scene.within(tray, pad, scene.DEST_PAD_HALF) and tray[2] < scene.TRAY_REST_Z + self.LEFT_PAD
            )
            if near:
                self.hold_steps += 1
            else:
                self._left_pad = True

    def summary(self) -> dict:
        return {name: getattr(self, name) for name in self.FIELDS}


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
    timing: dict = field(default_factory=dict)  # two-arm episodes: CoordinationTimer.summary()
    recoveries: int = 0  # times the wipe expert picked a lost sponge up again (WipeReturnExpert)

    @property
    def length(self) -> int:
        return len(self.actions)


def _with_pose_noise(
    actions: list[np.ndarray],
    noise: list[np.ndarray],
    arms: list[ArmScript],
    keep: float,
    rng: np.random.Generator,
    action_noise: float,
    precise_noise: float,
) -> list[np.ndarray]:
    """`actions` as executed with pose noise: each arm's noise takes one AR(1) step in place,
    n_t = keep n_(t-1) + sqrt(1 - keep^2) e_t, and is added (times `precise_noise` in a precise phase)."""
    executed = [a.copy() for a in actions]
    for a, n, arm in zip(executed, noise, arms, strict=True):
        n *= keep
        n += np.sqrt(1.0 - keep**2) * rng.normal(0.0, action_noise, size=6)
        scale = precise_noise if arm.precise else 1.0
        a[:6] = np.clip(a[:6] + scale * n, -1.0, 1.0)
    return executed


def _with_false_closes(
    executed: list[np.ndarray], false_close: list[int], grip_rng: np.random.Generator, gripper_noise: float
) -> list[np.ndarray]:
    """`executed` with false gripper closes: an open gripper starts one of 2-6 steps with probability
    `gripper_noise`; `false_close` (steps left per agent) is updated in place."""
    executed = [a.copy() for a in executed]
    for i, a in enumerate(executed):
        if a[6] != OPEN:
            false_close[i] = 0
            continue
        if false_close[i] == 0 and grip_rng.random() < gripper_noise:
            false_close[i] = int(grip_rng.integers(2, 7))
        if false_close[i] > 0:
            a[6] = CLOSE
            false_close[i] -= 1
    return executed


def run_episode(
    env,
    seed: int,
    mode: int | None = None,
    record: bool = True,
    expert=None,
    action_noise: float = 0.0,
    noise_correlation: float = 0.0,
    gripper_noise: float = 0.0,
    precise_noise: float = 1.0,
    recoveries: int = 0,
) -> Episode:
    """One expert episode; obs[t] and states[t] are what the agents saw before actions[t].

    With `action_noise` > 0 (DART-style noise injection), the env executes the expert's action plus
    Gaussian noise of that standard deviation on the six pose dimensions (clipped to [-1, 1]), while
    actions[t] records the expert's own action: the closed-loop expert then shows how to recover from
    the small deviations an imitating policy makes. `noise_correlation` rho makes the noise a
    stationary AR(1) process, n_t = rho n_(t-1) + sqrt(1 - rho^2) e_t, so it drifts the arm off the
    expert's path the way a policy's bias does. The noise stream derives from `seed`.

    With `gripper_noise` p > 0, each step on which the expert holds the gripper open starts, with
    probability p, a false close of 2-6 steps (the env executes CLOSE, the record keeps OPEN): the
    demos then show partly closed fingers away from the object followed by re-opening, so a policy
    cannot learn "fingers closing -> keep closing" from the proprioception alone. It has its own
    stream from `seed`, so p = 0 leaves the pose noise (and existing demos) unchanged.

    `precise_noise` scales the pose noise an arm executes while its script is in a precise phase
    (`Phase.precise`: lowering and releasing the tray or sponge at its goal), so the demos keep their
    recoveries while travelling but still end on the marker. 1 = the same noise everywhere. The noise
    process itself runs on unscaled, so the same seed draws the same stream at any scale.

    `recoveries` > 0 (wipe-return only) lets the expert pick up a sponge it lost, at most that many
    times (WipeReturnExpert); 0 is the expert of the earlier demos, step for step.
    """
    expert = expert or make_expert(env)
    if hasattr(expert, "set_recoveries"):
        expert.set_recoveries(recoveries)
    elif recoveries:
        raise ValueError(f"recoveries: the {env.task} expert has none (wipe_return only)")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xDA27]))
    noise = [np.zeros(6) for _ in range(env.n_agents)]
    keep = float(noise_correlation)
    grip_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x6219]))
    false_close = [0] * env.n_agents  # steps left of each agent's false close
    obs = env.reset(seed=seed, mode=mode)
    expert.reset()
    ep = Episode(task=env.task, mode=env.mode, mode_name=env.mode_name, seed=env.seed, success=False)
    timer = CoordinationTimer() if env.task == COLLAB_TASK else None
    done = False
    while not done:
        actions = expert.act()
        if record:
            ep.obs.append(obs)
            ep.states.append(env.flat_state())
        executed = actions
        if action_noise > 0:
            executed = _with_pose_noise(actions, noise, expert.arms, keep, rng, action_noise, precise_noise)
        if gripper_noise > 0:
            executed = _with_false_closes(executed, false_close, grip_rng, gripper_noise)
        obs, done, info = env.step(executed)
        if timer is not None:
            timer.update(env.env)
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
    ep.recoveries = int(getattr(expert, "recovered", 0))
    if timer is not None:
        ep.timing = timer.summary()
    return ep


# A two-arm demo "needs the hold" when robot 0 parks the tray while less than this share of the dirt
# is wiped and holds it at least HOLD_STEPS; robot 1 "waits" when it holds the sponge ready that long.
PARK_BEFORE_COVERAGE = 0.6
HOLD_STEPS = 30


def demo_pace(seed: int, index: int, attempt: int, pace) -> dict:
    """Speed factors of demo slot `index`: even slots slow the sponge arm (robot 0 then holds a parked
    tray over dirty tiles), odd slots the tray arm (robot 1 then waits with the sponge ready), by a
    factor drawn uniformly from [LO, HI]. Alternating keeps both kinds in every nested budget."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), int(attempt), 0x9ACE]))
    factor = float(rng.uniform(pace[0], pace[1]))
    return {"sponge": factor} if index % 2 == 0 else {"tray": factor}


def timing_summary(timings: list[dict]) -> dict:
    """Distribution of the two-arm demos' waits (alter.experts.rollout.CoordinationTimer fields)."""
    wiped = np.array([t["wiped_at_park"] for t in timings], dtype=float)
    hold = np.array([t["hold_steps"] for t in timings], dtype=float)
    wait = np.array([t["wait_steps"] for t in timings], dtype=float)

    def quartiles(x):
        x = x[np.isfinite(x)]
        return [float(v) for v in np.percentile(x, [0, 25, 50, 75, 100])] if len(x) else None

    needs_hold = (wiped < PARK_BEFORE_COVERAGE) & (hold >= HOLD_STEPS)
    return {
        "episodes": len(timings),
        "wiped_at_park_quartiles": quartiles(wiped),
        "hold_steps_quartiles": quartiles(hold),
        "wait_steps_quartiles": quartiles(wait),
        "hold_over_dirt": int(needs_hold.sum()),  # parked with < 60 % wiped and held >= 30 steps
        "sponge_wait": int((wait >= HOLD_STEPS).sum()),  # sponge held ready >= 30 steps
        "thresholds": {"park_before_coverage": PARK_BEFORE_COVERAGE, "steps": HOLD_STEPS},
    }


def format_timing(t: dict) -> str:
    def q(values):
        return "n/a" if values is None else " / ".join(f"{v:.3g}" for v in values)

    n = t["episodes"]
    return (
        f"two-arm timing over {n} demos (min / 25 % / median / 75 % / max):\n"
        f"  dirt wiped when the tray first rests on its pad: {q(t['wiped_at_park_quartiles'])}\n"
        f"  robot 0's hold on the pad (steps): {q(t['hold_steps_quartiles'])}\n"
        f"  robot 1's wait with the sponge ready (steps): {q(t['wait_steps_quartiles'])}\n"
        f"  parked over < {PARK_BEFORE_COVERAGE:.0%} wiped and held >= {HOLD_STEPS} steps: "
        f"{t['hold_over_dirt']}/{n}; sponge ready >= {HOLD_STEPS} steps before the tray clears: "
        f"{t['sponge_wait']}/{n}"
    )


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


@dataclass(frozen=True)
class DemoNoise:
    """How a demo file's expert is perturbed (`alter demos` options; alter.config.demo_options): DART-style
    AR(1) pose noise on the executed actions (`action_noise`, `noise_correlation`, scaled by
    `precise_noise` while lowering and releasing at the goal), false gripper closes (`gripper_noise`),
    and, for the two-arm task, one arm slowed per demo by a factor in `pace` (demo_pace); for the wipe,
    how many times the expert may pick up a sponge it lost (`recoveries`, run_episode)."""

    action_noise: float = 0.0
    noise_correlation: float = 0.0
    gripper_noise: float = 0.0
    precise_noise: float = 1.0
    pace: tuple[float, float] | None = None
    recoveries: int = 0


def record_demos(env, episodes: int, seed: int, out, noise: DemoNoise, progress: bool = True) -> dict:
    """Record `episodes` successful scripted-expert episodes of `env`'s task into the HDF5 file `out`
    (modes round robin; slot k tries seeds episode_seed(seed, k, attempt) until one succeeds, at most
    DEMO_MAX_ATTEMPTS times). The file is written atomically (EpisodeWriter). Returns the attempts, the
    per-mode expert statistics and, for the two-arm task, the demos' timing statistics, as the file's
    attributes hold them."""
    from alter.data.store import EpisodeWriter, env_metadata
    from alter.errors import AlterError
    from alter.logs import progress as progress_bar

    expert = make_expert(env)
    stats = {m: {"attempts": 0, "successes": 0, "lengths": []} for m in env.modes}
    extra = {
        "seed": seed,
        "episodes": episodes,
        "action_noise": noise.action_noise,
        "noise_correlation": noise.noise_correlation,
        "gripper_noise": noise.gripper_noise,
        "precise_noise": noise.precise_noise,
        "pace": list(noise.pace) if noise.pace is not None else [1.0, 1.0],
        "source": "scripted expert (alter.experts)",
        **({"recoveries": noise.recoveries} if noise.recoveries else {}),  # earlier files: none
    }
    recovered = 0  # kept demos in which the expert picked up a lost sponge
    timings = []
    with EpisodeWriter(out, env_metadata(env), extra) as writer:
        for index in progress_bar(range(episodes), f"demos {env.task}", "demo", disable=not progress):
            mode = index % len(env.modes)  # round robin over modes
            for attempt in range(DEMO_MAX_ATTEMPTS):
                if noise.pace is not None:
                    expert.set_pace(**demo_pace(seed, index, attempt, noise.pace))
                episode = run_episode(
                    env,
                    episode_seed(seed, index, attempt),
                    mode,
                    expert=expert,
                    action_noise=noise.action_noise,
                    noise_correlation=noise.noise_correlation,
                    gripper_noise=noise.gripper_noise,
                    precise_noise=noise.precise_noise,
                    recoveries=noise.recoveries,
                )
                s = stats[env.modes[mode]]
                s["attempts"] += 1
                if episode.success:
                    s["successes"] += 1
                    s["lengths"].append(episode.length)
                    writer.add(episode)
                    recovered += int(episode.recoveries > 0)
                    if episode.timing:
                        timings.append(episode.timing)
                    break
            else:
                raise AlterError(
                    f"{out}: the {env.task} expert failed {DEMO_MAX_ATTEMPTS} times in a row at episode "
                    f"{index} (mode {env.modes[mode]}); check the scene constants in alter/envs/scene.py"
                )
        summary = {
            m: {
                "attempts": s["attempts"],
                "successes": s["successes"],
                "success_rate": s["successes"] / max(s["attempts"], 1),
                "mean_length": float(np.mean(s["lengths"])) if s["lengths"] else None,
            }
            for m, s in stats.items()
        }
        writer.extra.update({"attempts": sum(s["attempts"] for s in stats.values()), "expert_stats": summary})
        if noise.recoveries:
            writer.extra["recovered_demos"] = recovered
        if timings:
            writer.extra["timing_stats"] = timing_summary(timings)
        return dict(writer.extra)
