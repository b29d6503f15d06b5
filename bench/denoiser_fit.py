"""Does the policy use its observation? One-step denoising error vs. sampled-chunk error on demos.

    .venv/bin/python bench/denoiser_fit.py --policy results/default/models/base \
        --data data/demos/default/source/place_return.hdf5 data/demos/default/source/wipe_return.hdf5 \
        --out results/bench/denoiser_fit.json

On one batch of training chunks (z-scored actions): the mean squared error of D(x + sigma n, sigma, o)
at fixed noise levels, and of chunks sampled from pure noise with the policy's own sampler. A smooth
20-step chunk can be denoised at low and middle sigma from the noisy chunk alone, so a small
one-step error says little; the error at large sigma and of the sampled chunks (close to 2x the
action variance when the observation is ignored) shows whether the observation is used.
"""

import argparse

import torch


def main() -> None:
    from alter.data.sampler import ChunkSampler, read_streams
    from alter.io import write_json_atomic
    from alter.policy import load_policy
    from alter.provenance import file_sha256, package_versions
    from alter.train import to_tensors

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="policy folder or .safetensors")
    parser.add_argument("--data", nargs="+", required=True, help="episode files the chunks come from")
    parser.add_argument("--rows", type=int, default=256)
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.05, 0.2, 1.0, 3.0, 10.0, 50.0])
    parser.add_argument("--out", default="results/bench/denoiser_fit.json")
    args = parser.parse_args()

    torch.set_num_threads(1)
    policy = load_policy(args.policy)
    model = policy.model_config
    keys = [k for k in model.obs_keys if k != "rgb"] + (["rgb"] if "rgb" in model.obs_keys else [])
    sampler = ChunkSampler(read_streams(args.data, keys), model.horizon)
    batch = to_tensors(sampler.sample(args.rows, seed=[5, 5, 5]))
    obs = policy.observation_tensors(batch)
    x = policy.normalisers["actions"].normalise(batch["actions"].float())
    noise = torch.randn(x.shape, generator=torch.Generator().manual_seed(0))
    one_step = {}
    with torch.no_grad():
        context = policy.encode(obs)
        denoise = policy.denoise_fn(context)  # the adapted denoiser D_base + Delta for ALTER policies
        for sigma in args.sigmas:
            s = torch.full((args.rows,), sigma)
            denoised = denoise(x + sigma * noise, s)
            one_step[str(sigma)] = float(((denoised - x) ** 2).mean())
    sampled = policy.sample_normalised(obs, torch.Generator().manual_seed(1))
    report = {
        "policy": args.policy,
        "data": {path: file_sha256(path) for path in args.data},
        "rows": args.rows,
        "action_variance": float(x.var()),
        "one_step_mse": one_step,
        "sampled_chunk_mse": float(((sampled - x) ** 2).mean()),
        "sampled_first_action_mse": float(((sampled - x)[:, 0] ** 2).mean()),
        "sampled_mse_per_dim": ((sampled - x) ** 2).mean((0, 1)).tolist(),
        "versions": package_versions(),
    }
    write_json_atomic(args.out, report)
    print(
        f"one-step mse {one_step}; sampled chunk mse {report['sampled_chunk_mse']:.3f} "
        f"(first action {report['sampled_first_action_mse']:.3f}; action variance {report['action_variance']:.3f})"
    )


if __name__ == "__main__":
    main()
