"""Diagnostics of policies and demos, behind `alter bench episode-ends`, `plan-consistency`, `denoiser-fit`
and `action-noise` (JSON under results/bench).

    episode_ends(task, episodes, seed, policy=...)   how a panel's episodes end (object pose, sub-goal steps)
    plan_consistency(policy, data)                    executed actions of rollouts vs the policy's fresh plans
    denoiser_fit(policy, data)                        one-step denoising error vs sampled-chunk error
    action_noise_open_loop(demos, episodes, sigmas)   stored demos replayed under Gaussian action noise
    action_noise_closed_loop(task, episodes, sigmas)  the scripted expert under the demos' noise
    collab_phases(agent)                              the two-arm phase of each `state` row (`bench loss --by-phase`)
    state_probe(panel, index, times, policies)        at one panel episode's states, what each policy's chunks do

Each returns the report its command writes (without the package versions, which the command adds).
"""

import collections
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from alter.errors import AlterError
from alter.logs import progress as progress_bar
from alter.study import PLACE_RETURN, ROBOT, WIPE_RETURN

# --- the phase a two-arm row's own state shows ---------------------------------------------------

# robot 0 (the tray arm): before its tray rests on the waiting pad / parked while the dirt is not yet
# wiped (the hold) / parked and wiped (the expert's release is due) / carrying it home;
# robot 1 (the sponge arm): before any tile is wiped / wiping / the task's coverage reached
COLLAB_PHASES = {
    0: ("to_pad", "parked_dirty", "parked_wiped", "returning"),
    1: ("before_wipe", "wiping", "wiped"),
}
PARKED_TOL = 0.015  # m: the tray's base centre this close to a waiting pad's centre (set down, not carried)


def collab_phase(agent: int, state: np.ndarray) -> str:
    """The phase of COLLAB_PHASES[agent] that one raw two-arm `state` row (alter.envs.observations)
    shows; the coverage is the task's (scene.COVERAGE_SUCCESS, the expert's release)."""
    from alter.envs import scene
    from alter.envs.observations import STATE_SLICES

    coverage = 1.0 - float(np.mean(state[STATE_SLICES["dirt_mask"]]))
    wiped = coverage >= scene.COVERAGE_SUCCESS
    if agent == 1:
        return "before_wipe" if coverage == 0.0 else "wiped" if wiped else "wiping"
    if agent != 0:
        raise AlterError(f"agent {agent}: the two-arm task has agents 0 and 1")
    if state[STATE_SLICES["return_pad_target"]][0] < 0.5:
        return "to_pad"
    offsets = [state[STATE_SLICES[f"tray_from_dest_pad{i}"]] for i in (0, 1)]
    if min(float(np.linalg.norm(o)) for o in offsets) < PARKED_TOL:
        return "parked_wiped" if wiped else "parked_dirty"
    return "returning"


def collab_phases(agent: int):
    """rows (N, state_dim) -> the phase name of each (held_out_loss's `row_groups`)."""
    return lambda rows: [collab_phase(agent, row) for row in np.asarray(rows)]


# --- what policies do at the states of one recorded two-arm episode ------------------------------

# the offset from an agent's finger pads to the grasp point of the object its own task picks up
GRASP_OFFSET = {0: "bar_from_pads", 1: "sponge_from_pads"}


def _probe_cell(policy, observation: dict[str, Any], unit: np.ndarray, samples: int, seed: int, steps: int):
    chunks = policy.act([observation] * samples, generator=seed)[:, :steps]  # (samples, steps, 7)
    toward = (chunks[:, :, :3] @ unit).mean(axis=1)  # per chunk, over its executed steps
    return {
        "toward_mean": float(toward.mean()),
        "toward_std": float(toward.std()),
        "gripper_mean": float(chunks[:, :, 6].mean()),
    }


def state_probe(
    panel: dict[str, Any],
    index: int,
    times: Sequence[int],
    policies: dict[str, Any],
    rollout: Any,
    agent: int = 0,
    samples: int = 32,
    seed: int = 7,
) -> dict[str, Any]:
    """Replay episode `index` of a two-arm panel (an `alter evaluate` report) with `rollout`, the panel's
    own policy (its seeds and sampler noise: the panel's episode again), and at each step of `times` ask
    every policy of `policies` {name: policy} for `samples` chunks on `agent`'s observation then, with
    and without the partner's objects in its state: the mean speed of the executed actions toward the
    agent's own grasp point (GRASP_OFFSET; action units, positive = closing in) and the gripper command
    (+1 closes). Every policy samples with the panel's sampler settings."""
    import torch

    from alter.envs import make
    from alter.envs.observations import STATE_SLICES, hide_partner_objects
    from alter.models.config import EvalConfig
    from alter.rollout import noise_seed, policy_env_kwargs, run_episode
    from alter.study import COLLAB_TASK

    if panel.get("task") != COLLAB_TASK:
        raise AlterError(
            f"the panel is of task {panel.get('task')!r}; the probe replays {COLLAB_TASK} episodes"
        )
    episodes = panel["per_episode"]
    if not 0 <= index < len(episodes):
        raise AlterError(f"episode {index}: the panel has episodes 0 ... {len(episodes) - 1}")
    sampling = EvalConfig.from_dict(panel["eval"], "the panel's eval")
    for policy in (rollout, *policies.values()):
        policy.eval_config = sampling
    episode = episodes[index]
    cap = sampling.max_steps
    env = make(COLLAB_TASK, **policy_env_kwargs(rollout.model_config, panel["env"]["robot"], cap))
    try:
        generator = torch.Generator().manual_seed(noise_seed(panel["panel_seed"], episode["seed"]))
        result = run_episode(env, rollout, episode["seed"], episode["mode"], sampling.replan_every, cap,
                             generator, record=True)  # fmt: skip
    finally:
        env.close()
    observations = result["episode"].obs
    late = [t for t in times if not 0 <= t < len(observations)]
    if late:
        raise AlterError(f"times {late}: the episode has steps 0 ... {len(observations) - 1}")
    rows = []
    for t in times:
        own = observations[t][agent]
        offset = own["state"][STATE_SLICES[GRASP_OFFSET[agent]]]
        unit = offset / max(float(np.linalg.norm(offset)), 1e-9)
        hidden = {**own, "state": hide_partner_objects(own["state"], agent)}
        row = {"t": t, "grasp_distance_cm": 100 * float(np.linalg.norm(offset)), "policies": {}}
        for name, policy in policies.items():
            row["policies"][name] = {
                view: _probe_cell(policy, obs, unit, samples, seed, sampling.replan_every)
                for view, obs in (("full", own), ("partner_hidden", hidden))
            }
        rows.append(row)
    return {
        "episode": index,
        "seed": episode["seed"],
        "mode": episode["mode"],
        "agent": agent,
        "success": bool(result["success"]),
        "length": int(result["length"]),
        "samples": samples,
        "sample_seed": seed,
        "eval": sampling.to_dict(),
        "rows": rows,
    }


# --- how episodes end ---------------------------------------------------------------------------

# the expert's settings and their defaults, as `alter demos` takes them (alter.experts.run_episode):
# its noise, and how many times it may pick up a sponge it lost
EXPERT_SETTINGS = {"action_noise": 0.0, "noise_correlation": 0.0, "gripper_noise": 0.0, "precise_noise": 1.0,
                   "recoveries": 0}  # fmt: skip
TIPPED_DEG = 30.0  # the object's up axis this far off vertical: tipped over
HELD_ABOVE = 0.01  # m above the resting height, with the fingers on it (not wide open): still held
OPEN_GAP = 0.08  # m: the Panda gripper's finger pads are ~8.6 cm apart when open
ENDS = {  # the failure classes of each source task, in the order they are tried (failure_class)
    WIPE_RETURN: ("not_wiped", "sponge_held", "sponge_tipped", "sponge_off_pad", "other"),
    PLACE_RETURN: ("never_lifted", "tray_held", "tray_tipped", "tray_off_target", "other"),
}


def tilt_deg(quat_wxyz) -> float:
    """How far a body's up axis is off vertical, in degrees."""
    x, y = quat_wxyz[1], quat_wxyz[2]
    up_z = 1.0 - 2.0 * (x * x + y * y)  # z component of the body's z axis in the world
    return float(np.degrees(np.arccos(np.clip(up_z, -1.0, 1.0))))


def _first(flags) -> int | None:
    hits = np.flatnonzero(flags)
    return int(hits[0]) if hits.size else None


def _task_object(raw) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(position, quaternion, resting height, target on the table) of the task's object now."""
    from alter.envs import scene

    if raw.HAS_SPONGE:
        target = scene.table_point(scene.SPONGE_PAD_OFFSETS[raw.sponge_side])
        return raw.sponge_pos(), raw.sponge_quat(), scene.SPONGE_REST_Z, target
    offset = scene.DEST_PAD_OFFSETS[raw.mode] if raw.mode < 2 else scene.RETURN_PAD_OFFSET
    return raw.tray_pos(), raw.tray_quat(), scene.TRAY_REST_Z, scene.table_point(offset)


def replay_track(env, episode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The task object's position and tilt (deg) and the coverage after every recorded step but the
    last, by replaying the episode's MuJoCo states from its reset (states[t]: before action t)."""
    raw = env.env
    env.reset(seed=episode.seed, mode=episode.mode)
    positions, tilts, coverages = [], [], []
    for flat in episode.states[1:]:
        env.replay_state(flat)
        pos, quat, _, _ = _task_object(raw)
        positions.append(pos)
        tilts.append(tilt_deg(quat))
        coverages.append(raw.coverage())
    return np.array(positions).reshape(-1, 3), np.array(tilts), np.array(coverages)


def failure_class(row: dict[str, Any], task: str) -> str:
    """The first of ENDS[task] that fits a failed episode's row (its final pose and sub-goals)."""
    from alter.envs import scene

    names = ENDS[task]
    held = row["object_height_cm"] > 100 * HELD_ABOVE and row["finger_gap_cm"] < 100 * OPEN_GAP
    if task == WIPE_RETURN and not row["wiped"]:
        return names[0]
    if task == PLACE_RETURN and row["first_lifted_step"] is None:
        return names[0]
    if held:
        return names[1]
    if row["object_tilt_deg"] > TIPPED_DEG:
        return names[2]
    if abs(row["object_height_cm"]) < 100 * scene.REST_HEIGHT_TOL:
        return names[3]
    return names[4]


def _episode_row(env, job: dict[str, Any], result: dict[str, Any], max_steps: int) -> dict[str, Any]:
    """One episode's row; the env must be at the episode's final state (the replay then moves it)."""
    from alter.envs import scene

    raw = env.env
    pos, quat, rest, target = _task_object(raw)
    row = {
        "seed": job["seed"], "mode": job["mode"], "success": result["success"], "length": result["length"],
        **result["subgoals"],
        "object_error_cm": round(scene.xy_error_cm(pos, target), 2),
        "object_height_cm": round(100.0 * (pos[2] - rest), 2),
        "object_tilt_deg": round(tilt_deg(quat), 1),
        "finger_gap_cm": round(100.0 * raw.finger_gap(0), 2),
    }  # fmt: skip
    positions, tilts, coverages = replay_track(env, result["episode"])
    if "recoveries" in result:  # the expert's: times it picked a lost sponge up again
        row["recoveries"] = result["recoveries"]
    row["capped"] = result["length"] >= max_steps and not result["success"]
    row["first_lifted_step"] = _first(positions[:, 2] - rest > scene.LIFTED)
    row["first_tipped_step"] = _first(tilts > TIPPED_DEG)
    if raw.HAS_SPONGE:
        row["first_wiped_step"] = _first(coverages >= scene.COVERAGE_SUCCESS)
    return row


def episode_ends(
    task: str,
    episodes: int,
    seed: int,
    policy: str | os.PathLike | None = None,
    expert: dict[str, float] | None = None,
    max_steps: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Where the episodes of a source-task panel end: `policy`'s (the episodes of `alter evaluate
    --episodes N --seed S [--max-steps C]`, one at a time), or, without a policy, the scripted expert's
    with the settings `expert` (EXPERT_SETTINGS' keys; the others at their defaults). Both stop at the same cap
    (alter.rollout.episode_cap)."""
    import torch

    from alter.envs import make, scene
    from alter.experts import run_episode as run_expert
    from alter.panels import make_panel
    from alter.rollout import env_subgoals, episode_cap, noise_seed, policy_env_kwargs, run_episode

    if task not in ENDS:
        raise AlterError(f"task {task!r}: choose a source task, {' or '.join(ENDS)}")
    start = time.perf_counter()
    unknown = sorted(set(expert or {}) - set(EXPERT_SETTINGS))
    if unknown:
        raise AlterError(f"expert setting {unknown[0]!r}: choose from {', '.join(EXPERT_SETTINGS)}")
    sampling, noise = None, EXPERT_SETTINGS | dict(expert or {})
    if policy is None:
        cap = episode_cap(max_steps, scene.EPISODE_CAP)
        env = make(task, max_steps=cap)
    else:
        from alter.checkpoints import load_policy

        loaded = load_policy(policy)
        sampling = loaded.eval_config.replace(**({"max_steps": max_steps} if max_steps else {}))
        env = make(task, **policy_env_kwargs(loaded.model_config, ROBOT))
        cap = episode_cap(sampling.max_steps, env.max_steps)
    rows = []
    panel = make_panel(episodes, seed, list(env.modes))
    for job in progress_bar(panel, f"episodes {task}", "episode", disable=not progress):
        if policy is None:
            episode = run_expert(env, job["seed"], env.modes.index(job["mode"]), record=True, **noise)
            result = {"success": bool(episode.success), "length": episode.length,
                      "subgoals": env_subgoals(env), "episode": episode,
                      "recoveries": episode.recoveries}  # fmt: skip
        else:
            generator = torch.Generator().manual_seed(noise_seed(seed, job["seed"]))
            result = run_episode(env, loaded, job["seed"], job["mode"], sampling.replan_every, cap,
                                 generator, record=True)  # fmt: skip
        rows.append(_episode_row(env, job, result, cap))
    env.close()
    for row in rows:
        row["end"] = "success" if row["success"] else failure_class(row, task)
    counts = collections.Counter(row["end"] for row in rows)
    return {
        "policy": str(policy) if policy is not None else "expert",
        "expert_noise": noise if policy is None else None,  # the expert's settings, recoveries included
        "task": task,
        "episodes": episodes,
        "panel_seed": seed,
        "eval": (sampling.to_dict() if sampling else {}) | {"max_steps": cap},
        "successes": counts["success"],
        "ends": dict(sorted(counts.items())),
        "wall_s": round(time.perf_counter() - start, 1),
        "rows": rows,
    }


# --- plans and denoising ------------------------------------------------------------------------

DENOISER_SIGMAS = (0.05, 0.2, 1.0, 3.0, 10.0, 50.0)  # low, middle and large noise levels


def plan_consistency(
    policy_path: str | os.PathLike, data: str | os.PathLike, episodes: int = 4, seed: int = 0
):
    """At every step of the first `episodes` episodes of a rollout file of `alter distill`, the squared
    z-scored gap between the executed action (action k of the chunk planned k = t mod replan_every steps
    before) and the first action of a fresh plan from the recorded observation, per offset k and dim."""
    import torch

    from alter.checkpoints import load_policy
    from alter.data.sampler import read_streams
    from alter.data.store import read_meta
    from alter.provenance import file_sha256

    sampling = read_meta(data).get("eval")
    if not isinstance(sampling, dict) or "replan_every" not in sampling:
        raise AlterError(f"{data}: no `eval` attribute; pass a rollout file of `alter distill`")
    replan = int(sampling["replan_every"])
    policy = load_policy(policy_path)
    keys = policy.model_config.obs_keys
    streams = read_streams([data], keys)[:episodes]
    normaliser = policy.normalisers["actions"]
    gaps: dict[int, list[np.ndarray]] = {k: [] for k in range(replan)}
    for stream in streams:
        steps = len(stream.actions)
        observations = [{key: stream.obs[key][t] for key in keys} for t in range(steps)]
        fresh = torch.as_tensor(policy.act(observations, seed)[:, 0])
        executed = torch.as_tensor(np.asarray(stream.actions, dtype=np.float32))
        z = (normaliser.normalise(fresh) - normaliser.normalise(executed)).numpy()
        for t in range(steps):
            gaps[t % replan].append(z[t] ** 2)
    per_offset = {k: np.mean(v, axis=0) for k, v in gaps.items() if v}
    return {
        "policy": str(policy_path),
        "data": {str(data): file_sha256(data)},
        "episodes": len(streams),
        "replan_every": replan,
        "z_squared_gap_by_offset": {str(k): float(v.mean()) for k, v in per_offset.items()},
        "z_squared_gap_by_offset_and_dim": {str(k): v.round(4).tolist() for k, v in per_offset.items()},
    }


def denoiser_fit(
    policy_path: str | os.PathLike, data: Sequence[str | os.PathLike], rows: int = 256, sigmas=DENOISER_SIGMAS
) -> dict[str, Any]:
    """On one batch of training chunks (z-scored actions): the mean squared error of D(x + sigma n, sigma, o)
    at each sigma, and of chunks sampled from pure noise with the policy's own sampler."""
    import torch

    from alter.checkpoints import load_policy
    from alter.data.sampler import ChunkSampler, read_streams
    from alter.provenance import file_sha256
    from alter.train import to_tensors

    policy = load_policy(policy_path)
    model = policy.model_config
    keys = [k for k in model.obs_keys if k != "rgb"] + (["rgb"] if "rgb" in model.obs_keys else [])
    sampler = ChunkSampler(read_streams(list(data), keys), model.horizon)
    batch = to_tensors(sampler.sample(rows, seed=[5, 5, 5]))
    obs = policy.observation_tensors(batch)
    x = policy.normalisers["actions"].normalise(batch["actions"].float())
    noise = torch.randn(x.shape, generator=torch.Generator().manual_seed(0))
    one_step = {}
    with torch.no_grad():
        denoise = policy.denoise_fn(policy.encode(obs))  # the adapted denoiser D_base + Delta for ALTER
        for sigma in sigmas:
            denoised = denoise(x + sigma * noise, torch.full((rows,), float(sigma)))
            one_step[str(sigma)] = float(((denoised - x) ** 2).mean())
    error = policy.sample_normalised(obs, torch.Generator().manual_seed(1)) - x
    return {
        "policy": str(policy_path),
        "data": {str(path): file_sha256(path) for path in data},
        "rows": rows,
        "action_variance": float(x.var()),
        "one_step_mse": one_step,
        "sampled_chunk_mse": float((error**2).mean()),
        "sampled_first_action_mse": float((error[:, 0] ** 2).mean()),
        "sampled_mse_per_dim": (error**2).mean((0, 1)).tolist(),
    }


# --- action noise -------------------------------------------------------------------------------


def action_noise_open_loop(
    demos: str | os.PathLike, episodes: int, sigmas: Sequence[float]
) -> dict[str, Any]:
    """Replay the first `episodes` noise-free demos from their seeds and modes with every action
    perturbed by N(0, sigma^2) per dimension (clipped to [-1, 1]); successes per sigma."""
    import alter.envs as envs
    from alter.data.sampler import ACTION_DIM
    from alter.data.store import read_demo, read_meta
    from alter.provenance import file_sha256

    meta = read_meta(demos)
    if float(meta.get("action_noise", 0.0) or 0.0) > 0:
        raise AlterError(f"{demos}: recorded with action noise; open-loop replay needs noise-free demos")
    env = envs.make(meta["task"], robot=meta["robot"], obs=("state",), max_steps=meta.get("max_steps"))
    n = meta["n_agents"]
    results = {}
    for sigma in sigmas:
        successes = 0
        for k in range(episodes):
            demo = read_demo(demos, k)
            env.reset(seed=demo["attrs"]["seed"], mode=demo["attrs"]["mode"])
            rng = np.random.default_rng(k)
            for action in demo["actions"]:
                noisy = np.clip(action + rng.normal(0.0, sigma, action.shape), -1, 1)
                env.step([noisy[ACTION_DIM * i : ACTION_DIM * (i + 1)] for i in range(n)])
            successes += bool(env.success())
        results[str(sigma)] = {"successes": successes, "episodes": episodes}
    env.close()
    return {"mode": "open_loop", "task": meta["task"], "results": results,
            "demos": str(demos), "demos_sha256": file_sha256(demos)}  # fmt: skip


def action_noise_closed_loop(
    task: str,
    episodes: int,
    sigmas: Sequence[float],
    correlation: float = 0.0,
    precise_noise: float = 1.0,
    seed: int = 7,
) -> dict[str, Any]:
    """The scripted expert's episodes with `action_noise` sigma (AR(1) coefficient `correlation`), as
    DART-style demos are collected: the share that succeeds is the share of attempts `alter demos` keeps."""
    import alter.envs as envs
    from alter.experts import episode_seed, make_expert, run_episode

    env = envs.make(task, obs=("state",))
    expert = make_expert(env)
    results = {}
    for sigma in sigmas:
        outcomes = []
        for k in range(episodes):
            mode = k % len(env.modes)
            episode = run_episode(
                env, episode_seed(seed, k), mode, record=False, expert=expert,
                action_noise=sigma, noise_correlation=correlation, precise_noise=precise_noise,
            )  # fmt: skip
            outcomes.append((env.modes[mode], bool(episode.success)))
        results[str(sigma)] = {
            "successes": sum(ok for _, ok in outcomes),
            "episodes": episodes,
            "successes_per_mode": {m: sum(ok for mm, ok in outcomes if mm == m) for m in env.modes},
        }
    env.close()
    return {"mode": "closed_loop", "task": task, "correlation": correlation,
            "precise_noise": precise_noise, "results": results}  # fmt: skip
