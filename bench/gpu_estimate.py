"""GPU-hours of the paper scale, estimated from counted FLOPs (no GPU was available to time it).

    .venv/bin/python bench/gpu_estimate.py --out results/bench/gpu_estimate.json

What is measured: the floating-point operations of one training step per sample (forward + backward,
torch.utils.flop_counter on the real paper-size modules: base denoiser, ALTER with head L, the
parameter-matched FS) and of one action chunk at inference (encoder + 99 denoiser calls of Heun 50).
What is assumed: the sustained throughput of the GPU (--tflops, default 100 TFLOP/s, about 10 % of an
H100's dense BF16 peak, a cautious figure for models of 17-25 M parameters). The job counts and step
numbers come from workflow/config/paper.yaml. Simulation and rendering run on CPUs and are not in
the GPU figure; the episode counts are reported so that their CPU time can be estimated separately.
"""

import argparse
import json

import torch
from torch.utils.flop_counter import FlopCounterMode


def count(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def main() -> None:
    from alter.config import load_config
    from alter.io import write_json_atomic
    from alter.methods import alter_loss
    from alter.models.config import get_scale
    from alter.models.sizing import base_parameters, head_config, head_parameters, match_from_scratch
    from alter.policy import AdaptedPolicy, DiffusionPolicy, base_denoising_loss
    from alter.provenance import package_versions

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tflops", type=float, default=100.0, help="assumed sustained TFLOP/s per GPU")
    parser.add_argument(
        "--batch", type=int, default=2, help="samples in the counted step (FLOPs scale linearly)"
    )
    parser.add_argument("--out", default="results/bench/gpu_estimate.json")
    args = parser.parse_args()

    scale = get_scale("paper")
    config = load_config("paper")
    model = scale.model.replace(proprio_dim=13)
    train, adapt, panels = scale.train, config["adapt"], config["panels"]
    b = args.batch
    generator = torch.Generator().manual_seed(0)

    def batch(rows: int, source=None) -> dict:
        out = {
            "rgb": torch.randint(0, 256, (rows, model.image_size, model.image_size, 3), dtype=torch.uint8),
            "proprio": torch.randn(rows, model.proprio_dim),
            "actions": torch.rand(rows, model.horizon, model.action_dim) * 2 - 1,
        }
        if source is not None:
            out["source"] = torch.tensor(source)
        return out

    def train_flops(policy, loss_fn, data) -> float:
        def step():
            loss = loss_fn(policy, data, generator)
            loss.backward()

        return count(step) / b

    base = DiffusionPolicy(model, scale.eval)
    per_sample = {"base": train_flops(base, base_denoising_loss(train), batch(b))}
    alter = AdaptedPolicy(model, head_config(model, "L"), scale.eval)
    per_sample["ALTER_L"] = train_flops(
        alter, alter_loss(train, 1.0), batch(b, [0] * (b // 2) + [1] * (b - b // 2))
    )
    target = base_parameters(model) + head_parameters(model, head_config(model, "L"))
    fs = DiffusionPolicy(match_from_scratch(model, target).model, scale.eval)
    per_sample["FS_L"] = train_flops(fs, base_denoising_loss(train), batch(b))
    base.eval()
    with torch.no_grad():
        chunk = count(
            lambda: base.act([{"rgb": batch(1)["rgb"][0].numpy(), "proprio": torch.randn(13).numpy()}])
        )

    mixed = adapt["collab_batch"] + adapt["replay_batch"]
    runs = {
        "base": (1, train.steps, train.batch_size, per_sample["base"]),
        # 4 methods x 3 budgets at head L, + ALTER and FS at XS/S/M (budget 20); FT runs cost like the base
        "ALTER": (3 + 3, adapt["steps"], mixed, per_sample["ALTER_L"]),
        "FS": (3 + 3, adapt["steps"], mixed, per_sample["FS_L"]),
        "FT-mixed": (3, adapt["steps"], mixed, per_sample["base"]),
        "FT-multi": (3, adapt["steps"], adapt["collab_batch"], per_sample["base"]),
    }
    flops = {k: n * steps * rows * f for k, (n, steps, rows, f) in runs.items()}
    n_adapt = sum(n for k, (n, *_) in runs.items() if k != "base")
    checkpoints = adapt["steps"] // adapt["checkpoint_every"]
    episodes = {
        "selection": n_adapt * checkpoints * panels["selection_episodes"],
        "coordination": n_adapt * panels["coordination_episodes"],
        "source": (n_adapt + 1) * 2 * panels["source_episodes"],
    }
    report = {
        "assumed_tflops": args.tflops,
        "train_flops_per_sample": per_sample,
        "inference_flops_per_chunk": chunk,
        "runs": {k: {"jobs": n, "steps": s, "batch": r} for k, (n, s, r, _) in runs.items()},
        "training_gpu_hours": {k: v / (args.tflops * 1e12) / 3600 for k, v in flops.items()},
        "episodes": episodes,
        "versions": package_versions(),
    }
    report["training_gpu_hours"]["total"] = sum(report["training_gpu_hours"].values())
    write_json_atomic(args.out, report)
    print(
        json.dumps(
            {k: report[k] for k in ("train_flops_per_sample", "training_gpu_hours", "episodes")}, indent=2
        )
    )


if __name__ == "__main__":
    main()
