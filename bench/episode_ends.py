"""Where a policy's source-task episodes end: the final object pose, whether it is still held, and when
each sub-goal was first reached, per episode and as counts of how the failures ended.

    .venv/bin/python bench/episode_ends.py --policy results/default/models/base --task wipe_return \
        --episodes 50 --seed 101 --out results/bench/episode_ends_wipe_return.json
    .venv/bin/python bench/episode_ends.py --expert --task wipe_return --episodes 40 --seed 101 \
        --action-noise 0.1 --noise-correlation 0.9 --gripper-noise 0.03 --precise-noise 0.3

With --expert the scripted expert runs the same episodes instead, with the demos' noise settings
(`alter demos --action-noise ...`; the default scale's are the ones above), so the two can be compared.

The episodes are those of `alter evaluate --episodes N --seed S [--max-steps C]` (same panel, same sampler noise, one
episode at a time). Each is rolled out with `alter.rollout.run_episode(record=True)` and then replayed
state by state (`AlterEnv.replay_state`) to read the privileged object poses at every step. A failure
is put in the first class that fits:
- wipe-return: `not_wiped` (coverage < 60 % at the end), `sponge_held` (above its resting height,
  the fingers not open), `sponge_tipped` (its up axis more than 30 deg off vertical),
  `sponge_off_pad` (resting, outside the pad), `other`;
- place-return: `never_lifted`, `tray_held`, `tray_tipped`, `tray_off_target`, `other`.
"""

import argparse
import collections
import json
import time

import numpy as np
import torch

NOISE_ARGS = ("action_noise", "noise_correlation", "gripper_noise", "precise_noise")
TIPPED_DEG = 30.0
HELD_ABOVE = 0.01  # m above the resting height, with the fingers on it (not wide open)
OPEN_GAP = 0.08  # m: the Panda gripper's finger pads are ~8.6 cm apart when open


def _tilt_deg(quat_wxyz) -> float:
    x, y = quat_wxyz[1], quat_wxyz[2]
    up_z = 1.0 - 2.0 * (x * x + y * y)  # z component of the body's z axis in the world
    return float(np.degrees(np.arccos(np.clip(up_z, -1.0, 1.0))))


def _first(flags) -> int | None:
    hits = np.flatnonzero(flags)
    return int(hits[0]) if hits.size else None


def replay_track(env, episode) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The task object's position and tilt (deg) and the coverage after every recorded step but the
    last, by replaying the episode's MuJoCo states from its reset (states[t]: before action t)."""
    raw = env.env
    env.reset(seed=episode.seed, mode=episode.mode)
    positions, tilts, coverages = [], [], []
    for flat in episode.states[1:]:
        env.replay_state(flat)
        positions.append(raw.sponge_pos() if raw.HAS_SPONGE else raw.tray_pos())
        tilts.append(_tilt_deg(raw.sponge_quat() if raw.HAS_SPONGE else raw.tray_quat()))
        coverages.append(raw.coverage())
    return np.array(positions).reshape(-1, 3), np.array(tilts), np.array(coverages)


def main() -> None:
    from tqdm import tqdm

    from alter.envs import make, scene
    from alter.experts import run_episode as run_expert
    from alter.io import write_json_atomic
    from alter.policy import load_policy
    from alter.provenance import package_versions
    from alter.rollout import env_subgoals, make_panel, noise_seed, policy_env_kwargs, run_episode

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", help="policy folder or .safetensors")
    who.add_argument("--expert", action="store_true", help="the scripted expert, with the noise below")
    parser.add_argument("--action-noise", type=float, default=0.0, help="expert only (as `alter demos`)")
    parser.add_argument("--noise-correlation", type=float, default=0.0, help="expert only")
    parser.add_argument("--gripper-noise", type=float, default=0.0, help="expert only")
    parser.add_argument("--precise-noise", type=float, default=1.0, help="expert only")
    parser.add_argument("--task", required=True, choices=("place_return", "wipe_return"))
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=101, help="panel seed (as `alter evaluate --seed`)")
    parser.add_argument(
        "--max-steps", type=int, help="episode cap (as `alter evaluate --max-steps`; default: the env's)"
    )
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="default results/bench/episode_ends_TASK.json")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    out_path = args.out or f"results/bench/episode_ends_{args.task}.json"

    start = time.perf_counter()
    if args.expert:
        sampling = None
        env = make(args.task, **({"max_steps": args.max_steps} if args.max_steps else {}))
        max_steps = env.max_steps
    else:
        policy = load_policy(args.policy)
        sampling = policy.eval_config
        env = make(args.task, **policy_env_kwargs(policy.model_config, "Kinova3"))
        max_steps = min(args.max_steps or sampling.max_steps or env.max_steps, env.max_steps)
    raw = env.env
    rows = []
    for job in tqdm(make_panel(args.episodes, args.seed, list(env.modes)), desc=f"episodes {args.task}"):
        if args.expert:
            episode = run_expert(env, job["seed"], env.modes.index(job["mode"]), record=True,
                                 action_noise=args.action_noise, noise_correlation=args.noise_correlation,
                                 gripper_noise=args.gripper_noise, precise_noise=args.precise_noise)  # fmt: skip
            result = {"success": bool(episode.success), "length": episode.length,
                      "subgoals": env_subgoals(env), "episode": episode}  # fmt: skip
        else:
            generator = torch.Generator().manual_seed(noise_seed(args.seed, job["seed"]))
            result = run_episode(env, policy, job["seed"], job["mode"], sampling.replan_every, max_steps,
                                 generator, record=True)  # fmt: skip
        # the env is at the episode's final state now: read it before the replay moves it
        if raw.HAS_SPONGE:
            pos, quat, rest = raw.sponge_pos(), raw.sponge_quat(), scene.SPONGE_REST_Z
            target = scene.table_point(scene.SPONGE_PAD_OFFSETS[raw.sponge_side])
        else:
            pos, quat, rest = raw.tray_pos(), raw.tray_quat(), scene.TRAY_REST_Z
            target = scene.table_point(
                scene.DEST_PAD_OFFSETS[raw.mode] if raw.mode < 2 else scene.RETURN_PAD_OFFSET
            )
        final = {
            "object_error_cm": round(scene.xy_error_cm(pos, target), 2),
            "object_height_cm": round(100.0 * (pos[2] - rest), 2),
            "object_tilt_deg": round(_tilt_deg(quat), 1),
            "finger_gap_cm": round(100.0 * raw.finger_gap(0), 2),
        }
        positions, tilts, coverages = replay_track(env, result["episode"])
        heights = positions[:, 2] - rest
        row = {"seed": job["seed"], "mode": job["mode"], "success": result["success"],
               "length": result["length"], **result["subgoals"], **final}  # fmt: skip
        row["capped"] = result["length"] >= max_steps and not result["success"]
        row["first_lifted_step"] = _first(heights > scene.LIFTED)
        row["first_tipped_step"] = _first(tilts > TIPPED_DEG)
        if raw.HAS_SPONGE:
            row["first_wiped_step"] = _first(coverages >= scene.COVERAGE_SUCCESS)
        rows.append(row)

    def failure_class(r) -> str:
        held = r["object_height_cm"] > 100 * HELD_ABOVE and r["finger_gap_cm"] < 100 * OPEN_GAP
        name = "sponge" if args.task == "wipe_return" else "tray"
        if args.task == "wipe_return" and not r["wiped"]:
            return "not_wiped"
        if args.task == "place_return" and r["first_lifted_step"] is None:
            return "never_lifted"
        if held:
            return f"{name}_held"
        if r["object_tilt_deg"] > TIPPED_DEG:
            return f"{name}_tipped"
        if abs(r["object_height_cm"]) < 100 * scene.REST_HEIGHT_TOL:
            return f"{name}_off_target" if args.task == "place_return" else "sponge_off_pad"
        return "other"

    for r in rows:
        r["end"] = "success" if r["success"] else failure_class(r)
    counts = collections.Counter(r["end"] for r in rows)
    report = {
        "policy": args.policy or "expert",
        "expert_noise": {k: getattr(args, k) for k in NOISE_ARGS} if args.expert else None,
        "task": args.task,
        "episodes": args.episodes,
        "panel_seed": args.seed,
        "eval": (sampling.to_dict() if sampling else {}) | {"max_steps": max_steps},
        "successes": counts["success"],
        "ends": dict(sorted(counts.items())),
        "wall_s": round(time.perf_counter() - start, 1),
        "versions": package_versions(),
        "rows": rows,
    }
    write_json_atomic(out_path, report)
    env.close()
    print(json.dumps({k: report[k] for k in ("task", "episodes", "successes", "ends", "wall_s")}))


if __name__ == "__main__":
    main()
