"""How precise must a policy be? Replay stored expert demos open loop with Gaussian action noise.

    .venv/bin/python bench/action_noise.py --demos data/demos/default/source/place_return.hdf5 \
        --episodes 10 --sigmas 0 0.02 0.05 --out results/bench/action_noise.json

Each demo is replayed from its own seed and mode; every action gets i.i.d. N(0, sigma^2) noise per
dimension (clipped to [-1, 1]). The success rate at a sigma is an upper bound on what a policy whose
per-step action error is of that size can expect without closed-loop correction.
"""

import argparse
import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    import alter.envs as envs
    from alter.data.store import read_demo, read_meta
    from alter.io import write_json_atomic
    from alter.provenance import file_sha256, package_versions

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.02, 0.05])
    parser.add_argument("--out", default="results/bench/action_noise.json")
    args = parser.parse_args()

    meta = read_meta(args.demos)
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
    write_json_atomic(args.out, {"demos": args.demos, "demos_sha256": file_sha256(args.demos),
                                 "task": meta["task"], "results": results, "versions": package_versions()})  # fmt: skip


if __name__ == "__main__":
    main()
