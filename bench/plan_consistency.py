"""Do a policy's plans agree with its own later plans? Executed actions of rollouts vs fresh plans.

    .venv/bin/python bench/plan_consistency.py --policy results/default/models/base \
        --data data/replay/default/place_return.hdf5 --out results/bench/plan_consistency.json

A rollout file of `alter distill` records the actions its policy executed: at a step k steps into a
plan (k = t mod eval.replan_every) that is action k of the chunk planned at t - k. At every step of the
first --episodes episodes this bench samples a fresh chunk from the recorded observation and compares
its first action with the executed one, in z-scored units (the policy's action normaliser), per plan
offset k and action dimension. At k = 0 the two are the same kind of sample (their gap is the
sampler's spread); a gap that grows with k means the plan's later actions are not what the policy
would do once it gets there: the open-loop part of each chunk drifts from the closed-loop policy.
"""

import argparse
import json

import numpy as np
import torch


def main() -> None:
    import h5py

    from alter.data.sampler import read_streams
    from alter.io import write_json_atomic
    from alter.policy import load_policy
    from alter.provenance import file_sha256, package_versions

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="policy folder or .safetensors")
    parser.add_argument("--data", required=True, help="a rollout file written by `alter distill`")
    parser.add_argument("--episodes", type=int, default=4, help="the first N episodes of the file")
    parser.add_argument("--seed", type=int, default=0, help="sampler noise")
    parser.add_argument("--out", default="results/bench/plan_consistency.json")
    args = parser.parse_args()

    with h5py.File(args.data, "r") as file:
        if "eval" not in file.attrs:
            raise SystemExit(f"{args.data}: no `eval` attribute; pass a rollout file of `alter distill`")
        replan = int(json.loads(file.attrs["eval"])["replan_every"])
    policy = load_policy(args.policy)
    keys = policy.model_config.obs_keys
    streams = read_streams([args.data], keys)[: args.episodes]
    normaliser = policy.normalisers["actions"]
    gaps: dict[int, list[np.ndarray]] = {k: [] for k in range(replan)}
    for stream in streams:
        steps = len(stream.actions)
        observations = [{key: stream.obs[key][t] for key in keys} for t in range(steps)]
        fresh = torch.as_tensor(policy.act(observations, args.seed)[:, 0])
        executed = torch.as_tensor(np.asarray(stream.actions, dtype=np.float32))
        z = (normaliser.normalise(fresh) - normaliser.normalise(executed)).numpy()
        for t in range(steps):
            gaps[t % replan].append(z[t] ** 2)
    per_offset = {k: np.mean(v, axis=0) for k, v in gaps.items() if v}
    report = {
        "policy": args.policy,
        "data": {args.data: file_sha256(args.data)},
        "episodes": len(streams),
        "replan_every": replan,
        "z_squared_gap_by_offset": {str(k): float(v.mean()) for k, v in per_offset.items()},
        "z_squared_gap_by_offset_and_dim": {str(k): v.round(4).tolist() for k, v in per_offset.items()},
        "versions": package_versions(),
    }
    write_json_atomic(args.out, report)
    for k, v in per_offset.items():
        print(f"offset {k:2d}: mean squared z gap {v.mean():.3f}  per dim {[round(float(x), 2) for x in v]}")


if __name__ == "__main__":
    main()
