"""How precise must a policy be? Expert episodes under Gaussian action noise, open or closed loop.

    # open loop: replay stored expert demos (recorded without noise) with i.i.d. noise per dimension
    .venv/bin/python bench/action_noise.py --demos DEMOS.hdf5 --episodes 10 --sigmas 0 0.02 0.05 \
        --out results/bench/action_noise_open.json
    # closed loop: the scripted expert reacts to the state while noise perturbs what is executed
    .venv/bin/python bench/action_noise.py --expert place_return --episodes 12 --sigmas 0.1 0.2 \
        --correlation 0.9 --out results/bench/action_noise_closed.json

Open loop, each demo is replayed from its own seed and mode with every action perturbed by
N(0, sigma^2) per dimension (clipped to [-1, 1]): an upper bound on what a policy whose per-step
error is of that size can expect without correction (demos recorded with `demos.action_noise` > 0
do not replay open loop; pass noise-free ones). Closed loop runs alter.experts.run_episode with
`action_noise` / `noise_correlation`, exactly how DART-style demos are collected: its success rate is
the share of collection attempts that are kept.
"""

import argparse
import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def open_loop(args, envs, read_demo, read_meta) -> dict:
    meta = read_meta(args.demos)
    if float(meta.get("action_noise", 0.0) or 0.0) > 0:
        raise SystemExit(f"{args.demos}: recorded with action noise; open-loop replay needs noise-free demos")
    env = envs.make(meta["task"], robot=meta["robot"], obs=("state",), max_steps=meta.get("max_steps"))
    results = {}
    for sigma in args.sigmas:
        successes = 0
        for k in range(args.episodes):
            demo = read_demo(args.demos, k)
            env.reset(seed=demo["attrs"]["seed"], mode=demo["attrs"]["mode"])
            rng = np.random.default_rng(k)
            n = meta["n_agents"]
            for action in demo["actions"]:
                noisy = np.clip(action + rng.normal(0.0, sigma, action.shape), -1, 1)
                env.step([noisy[7 * i : 7 * i + 7] for i in range(n)])
            successes += bool(env.success())
        results[str(sigma)] = {"successes": successes, "episodes": args.episodes}
        print(f"{meta['task']}: sigma={sigma}: {successes}/{args.episodes} succeed open loop")
    env.close()
    return {"mode": "open_loop", "task": meta["task"], "results": results}


def closed_loop(args, envs) -> dict:
    from alter.experts import episode_seed, make_expert, run_episode

    env = envs.make(args.expert, obs=("state",))
    expert = make_expert(env)
    results = {}
    for sigma in args.sigmas:
        outcomes = []
        for k in range(args.episodes):
            seed = episode_seed(args.seed, k)
            episode = run_episode(
                env, seed, k % len(env.modes), record=False, expert=expert,
                action_noise=sigma, noise_correlation=args.correlation, precise_noise=args.precise_noise,
            )  # fmt: skip
            outcomes.append((env.modes[k % len(env.modes)], bool(episode.success)))
        per_mode = {m: sum(ok for mm, ok in outcomes if mm == m) for m in env.modes}
        successes = sum(ok for _, ok in outcomes)
        results[str(sigma)] = {
            "successes": successes,
            "episodes": args.episodes,
            "successes_per_mode": per_mode,
        }
        print(
            f"{args.expert}: sigma={sigma} rho={args.correlation}: {successes}/{args.episodes} succeed closed loop"
        )
    env.close()
    return {
        "mode": "closed_loop",
        "task": args.expert,
        "correlation": args.correlation,
        "precise_noise": args.precise_noise,
        "results": results,
    }


def main() -> None:
    import alter.envs as envs
    from alter.data.store import read_demo, read_meta
    from alter.io import write_json_atomic
    from alter.provenance import file_sha256, package_versions

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--demos", help="stored noise-free expert demos (open loop)")
    source.add_argument("--expert", choices=envs.TASKS, help="run the scripted expert (closed loop)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.02, 0.05])
    parser.add_argument("--correlation", type=float, default=0.0, help="AR(1) coefficient (closed loop)")
    parser.add_argument(
        "--precise-noise", type=float, default=1.0, help="noise factor in the precise phases (closed loop)"
    )
    parser.add_argument("--seed", type=int, default=7, help="episode seeds (closed loop)")
    parser.add_argument("--out", default="results/bench/action_noise.json")
    args = parser.parse_args()

    if args.demos:
        report = open_loop(args, envs, read_demo, read_meta)
        report |= {"demos": args.demos, "demos_sha256": file_sha256(args.demos)}
    else:
        report = closed_loop(args, envs)
    write_json_atomic(args.out, report | {"versions": package_versions()})


if __name__ == "__main__":
    main()
