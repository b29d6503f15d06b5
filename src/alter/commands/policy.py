"""`alter params`, `alter pretrain`, `alter evaluate`, `alter bench policy`: the diffusion policies.

`alter evaluate --policy DIR` takes any checkpoint (base, ALTER, FS, FT-mixed, FT-multi);
`alter params` adds the coordination-head sizes and their parameter-matched FS networks.

Model/train/eval settings per scale come from workflow/config/SCALE.yaml (alter.models.config.get_scale).
"""

import argparse
import json
import sys

from alter.commands import (
    ROBOT,
    ROBOTS,
    SIZES,
    TASKS,
    add_device_argument,
    add_protocol_scale,
    add_restart_flag,
    add_scale_arguments,
    bench_group,
    fill_from_scale,
)
from alter.study import CEILING_PARTNERS, PANELS


def params(args: argparse.Namespace) -> int:
    from alter.models.dit import DiT, parameter_breakdown
    from alter.models.sizing import sizes_report
    from alter.pretrain import scale_model

    model = scale_model(args.scale, args.state_dim, args.proprio_dim)
    counts = parameter_breakdown(DiT(model))
    report = {
        "scale": args.scale,
        "base_total": counts["total"],
        "breakdown": counts,
        "model": model.to_dict(),
        **sizes_report(model),  # heads: {size: trainable, total, config}; fs_matched: {size: params, ...}
    }
    json.dump(report, sys.stdout, indent=2, sort_keys=True)
    print()
    return 0


def pretrain(args: argparse.Namespace) -> int:
    from alter.devices import resolve_device
    from alter.errors import AlterError
    from alter.models.config import get_scale
    from alter.pretrain import pretrain_base

    device = resolve_device(args.device)  # before any work: --device cuda without CUDA fails at once
    scale = get_scale(args.scale, args.override)
    train_config = scale.train
    if args.steps is not None:
        if args.steps < 1:
            raise AlterError(f"--steps {args.steps}: must be at least 1")
        every = min(train_config.checkpoint_every, args.steps)
        log_every = min(train_config.log_every, every)
        every -= every % log_every
        train_config = train_config.replace(steps=args.steps, checkpoint_every=every, log_every=log_every)
    if args.batch_size is not None:
        train_config = train_config.replace(batch_size=args.batch_size)
    result = pretrain_base(
        args.data,
        args.out,
        scale.model,
        train_config,
        scale.eval,
        seed=args.seed,
        threads=args.threads,
        device=device,
        scale=args.scale,
        restart_changed=args.restart_changed,
        overrides=args.override,
    )
    print(f"pretrained {args.out}: {result.step} steps, final loss {result.final_loss:.4f}, "
          f"{result.samples_per_s:.0f} samples/s")  # fmt: skip
    return 0


def resolve_panel(args: argparse.Namespace) -> None:
    """Fill `alter evaluate`'s unset options from --scale and --panel (alter.config.panel_options),
    and --expert-agents / --hide-partner-objects from --partner; then the plain defaults."""
    from alter.config import panel_options
    from alter.errors import AlterError

    if (args.scale is None) != (args.panel is None):
        raise AlterError("--scale and --panel: give both (a panel of that scale's config) or neither")
    if args.partner is not None and args.panel != "ceiling":
        raise AlterError(f"--partner {args.partner}: only the ceiling panel has partners (--panel ceiling)")
    fallbacks = {
        "workers": 1,
        "batch_episodes": 1,
        "robot": ROBOT,
        "expert_agents": [],
        "hide_partner_objects": [],
    }
    if args.partner is not None:  # the partner's arms, before the plain defaults
        experts, hidden = CEILING_PARTNERS[args.partner]
        fallbacks.update(expert_agents=list(experts), hide_partner_objects=list(hidden))
    fill_from_scale(
        args, lambda config: panel_options(config, args.panel, args.task), fallbacks, ("episodes", "seed")
    )


def evaluate(args: argparse.Namespace) -> int:
    from alter.checkpoints import load_policy
    from alter.devices import resolve_device
    from alter.panels import evaluate_panel
    from alter.rollout import device_policy_loader

    device = resolve_device(args.device)
    resolve_panel(args)
    sampling = load_policy(args.policy).eval_config  # any kind: base, ALTER, FS, FT-mixed, FT-multi
    changes = {
        "sampler": args.sampler,
        "steps": args.sampler_steps,
        "replan_every": args.replan_every,
        "noise_scale": args.noise_scale,
        "max_steps": args.max_steps,
    }
    sampling = sampling.replace(**{k: v for k, v in changes.items() if v is not None})
    report = evaluate_panel(
        args.policy,
        args.task,
        args.episodes,
        args.seed,
        out=args.out,
        workers=args.workers,
        sampling=sampling,
        robot=args.robot,
        threads_per_worker=args.threads_per_worker,
        batch_episodes=args.batch_episodes,
        expert_agents=args.expert_agents,
        hide_partner=args.hide_partner_objects,
        load_policy=device_policy_loader(device),
    )
    print(f"{args.task}: {report['successes']}/{report['episodes']} successes -> {args.out}")
    parts = report.get("subgoals") or {}
    reached = [
        f"{k} {v}/{parts['episodes']}" for k, v in parts.items() if k != "episodes" and isinstance(v, int)
    ]
    if reached:
        print("sub-goals reached at the end: " + ", ".join(reached))
    return 0


def median_of(runs: list[dict]) -> dict:
    """The runs' common structure with every number replaced by its median over the runs (ratios
    included: the median of per-run ratios, each from one run's own base and ALTER times)."""
    import statistics

    first = runs[0]
    out = {}
    for key, value in first.items():
        if isinstance(value, dict):
            out[key] = median_of([run[key] for run in runs])
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            median = statistics.median(run[key] for run in runs)
            out[key] = type(value)(median) if isinstance(value, int) and median == int(median) else median
        else:
            out[key] = value
    return out


def bench_policy(args: argparse.Namespace) -> int:
    import platform

    import torch

    from alter.io import write_json_atomic
    from alter.logs import stage
    from alter.models.config import get_scale
    from alter.provenance import package_versions

    torch.set_num_threads(args.threads)
    report = {"cpu": platform.processor() or platform.machine(), "threads": args.threads,
              "versions": package_versions(), "scales": {}}  # fmt: skip
    plan = {
        "default": (args.default_steps, None),
        "paper": (args.paper_steps, args.paper_batch),
        "smoke": (10, None),
    }
    from alter.benchmarks import benchmark_policy
    from alter.pretrain import scale_model

    for name in args.scales:
        scale = get_scale(name)
        steps, batch = plan.get(name, (args.default_steps, None))
        batch = batch or scale.train.batch_size
        with stage(f"bench {name}: {args.repeats} x ({steps} training steps of batch {batch}, inference)"):
            model = scale_model(name)
            runs = []
            for _ in range(args.repeats):
                runs.append(benchmark_policy(model, scale.train, scale.eval, steps, batch, threads=args.threads,
                                      head_sizes=args.head_sizes))  # fmt: skip
        result = median_of(runs)  # each figure: the median over the runs
        result["runs"] = args.repeats
        report["scales"][name] = result
        train, infer = result["train"], result["inference"]
        print(f"{name}: {result['parameters']['total']:,} parameters, {train['samples_per_s']:.0f} samples/s "
              f"(batch {batch}), {infer['chunk_ms']:.1f} ms per chunk ({infer['sampler']} "
              f"{infer['sampler_steps']} steps = {infer['denoiser_calls_per_chunk']} calls, "
              f"{infer['denoiser_call_ms']:.2f} ms per call, encode {infer['encode_ms']:.2f} ms); "
              f"training spent {100 * train['compute_fraction']:.1f} % of its time off the data path")  # fmt: skip
        for size, alter in result["alter_inference"].items():
            print(f"{name}: ALTER {size}: {alter['chunk_ms']:.1f} ms per chunk = "
                  f"{alter['chunk_ms_vs_base']:.2f}x the base; 16 chunks per call "
                  f"{alter['chunks_x16_ms_vs_base']:.2f}x ({alter['chunks_x16_gflop']:.2f} GFLOP against "
                  f"{infer['chunks_x16_gflop']:.2f}, {alter['chunks_x16_gflop_vs_base']:.2f}x; "
                  f"{alter['chunks_x16_gflop_per_s']:.1f} GFLOP/s against {infer['chunks_x16_gflop_per_s']:.1f})")  # fmt: skip
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}")
    return 0


def bench_loader(args: argparse.Namespace) -> int:
    """Samples/s of the training data path (alter.benchmarks.benchmark_loader), beside the GPU training
    rate it must feed when `alter bench gpu-check` has measured one (--gpu-rates)."""
    from pathlib import Path

    from alter.benchmarks import benchmark_loader
    from alter.devices import resolve_device
    from alter.io import read_json, write_json_atomic
    from alter.pretrain import scale_model
    from alter.provenance import package_versions

    device = resolve_device(args.device)
    model = scale_model(args.scale)
    report = benchmark_loader(
        model, args.batch, args.batches, args.episodes, args.length, device, args.threads
    )
    report |= {"scale": args.scale, "versions": package_versions(), "feeds": None}
    best = max(v for v in report["samples_per_s"].values() if v is not None)
    if args.gpu_rates and Path(args.gpu_rates).exists():
        measured = read_json(args.gpu_rates)
        need = measured["train"]["base"]["samples_per_s"]
        report["feeds"] = {"gpu_rates": str(args.gpu_rates), "gpu": measured.get("gpu"),
                           "device": measured["device"], "base_samples_per_s": need,
                           "loader_over_training": best / need}  # fmt: skip
    write_json_atomic(args.out, report)
    rates = ", ".join(f"{k} {v:.0f}" for k, v in report["samples_per_s"].items() if v is not None)
    print(f"loader ({args.scale}, batch {args.batch}, {report['bytes_per_batch'] / 2**20:.1f} MiB per batch, "
          f"device {device}): {rates} samples/s")  # fmt: skip
    if report["feeds"]:
        print(f"the base trains at {need:.0f} samples/s on {report['feeds']['device']}: the loader delivers "
              f"{report['feeds']['loader_over_training']:.2f}x that")  # fmt: skip
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def bench_caps(args: argparse.Namespace) -> int:
    """Success against the episode cap, re-read from panels run at a long cap (alter.metrics.success_by_cap)."""
    from pathlib import Path

    from alter.errors import AlterError
    from alter.io import write_json_atomic
    from alter.metrics import success_by_cap
    from alter.report.results import read_result

    report = {"caps": sorted(args.caps), "panels": {}}
    for path in args.panels:
        panel = read_result(Path(path))
        cap = int(panel["eval"]["max_steps"])
        if max(args.caps) > cap:
            raise AlterError(f"{path}: run at a cap of {cap} steps; ask for caps up to {cap} only")
        report["panels"][path] = {
            "task": panel["task"], "episodes": panel["episodes"], "panel_cap": cap,
            "policy_path": panel.get("policy_path"), "expert_agents": panel.get("expert_agents", []),
            "hide_partner": panel.get("hide_partner", []),
            "by_cap": success_by_cap(panel["per_episode"], sorted(args.caps)),
        }  # fmt: skip
    write_json_atomic(args.out, report)
    for path, entry in report["panels"].items():
        cells = ", ".join(f"{c}: {v['successes']}/{v['trials']}" for c, v in entry["by_cap"].items())
        print(f"{path} ({entry['task']}): {cells}")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def bench_loss(args: argparse.Namespace) -> int:
    """The denoising objective of policies on the rows of an episode file, per agent, optionally with
    the partner's objects hidden (alter.pretrain.held_out_loss)."""
    from dataclasses import replace

    from alter.checkpoints import load_policy
    from alter.data.sampler import ChunkSampler
    from alter.diagnostics import COLLAB_PHASES, collab_phases
    from alter.errors import AlterError
    from alter.io import write_json_atomic
    from alter.methods import first_episodes
    from alter.models.config import get_scale
    from alter.pretrain import held_out_loss
    from alter.provenance import package_versions

    train = get_scale(args.scale).train
    policies = [(path, load_policy(path)) for path in args.policies]
    keys = {key for _, policy in policies for key in policy.model_config.obs_keys}
    keys = sorted(keys | {"state"} if args.by_phase else keys)  # the phases read each row's state
    streams = first_episodes(args.data, keys, args.episodes)
    agents = sorted({s.agent for s in streams})
    if args.hide_partner_objects and agents != [0, 1]:
        raise AlterError(f"{args.data}: --hide-partner-objects needs two-arm episodes (place_wipe demos)")
    if args.by_phase and agents != [0, 1]:
        raise AlterError(f"{args.data}: --by-phase needs two-arm episodes (place_wipe demos)")
    views = [("full", streams)]
    if args.hide_partner_objects:
        from alter.envs.observations import hide_partner_objects

        hidden = [
            replace(s, obs={**s.obs, "state": hide_partner_objects(s.obs["state"], s.agent)}) for s in streams
        ]
        views.append(("partner_hidden", hidden))
    report = {"data": str(args.data), "episodes": args.episodes, "scale": args.scale,
              "p_mean": train.p_mean, "p_std": train.p_std, "seed": args.seed, "versions": package_versions(),
              "policies": {}}  # fmt: skip
    for path, policy in policies:
        entry = report["policies"][str(path)] = {}
        for view, rows in views:
            for agent in agents:
                sampler = ChunkSampler([s for s in rows if s.agent == agent], policy.model_config.horizon)
                groups = collab_phases(agent) if args.by_phase else None
                result = held_out_loss(policy, sampler, train, args.batches, args.rows, args.seed, groups)
                if groups is not None:
                    result["phases"] = result.pop("groups")
                entry[f"{view}/agent{agent}"] = result
                found = result.get("phases", {})
                phases = "".join(  # in the phases' order
                    f", {p} {found[p]['loss']:.4f} ({found[p]['rows']})"
                    for p in COLLAB_PHASES[agent]
                    if p in found
                )
                print(
                    f"{path}: {view}, agent {agent}: loss {result['loss']:.4f} "
                    f"(batch std {result['batch_std']:.4f}){phases}"
                )
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _add_params_parser(subparsers: argparse._SubParsersAction, scales: list[str]) -> None:
    """`alter params`: the parameter counts of a scale's base, its heads and the matched FS networks."""
    parser = subparsers.add_parser(
        "params",
        help="parameter counts: base, coordination heads, matched FS (JSON)",
        description="Count the parameters of a scale's base policy, of each coordination-head size and "
        "of the parameter-matched FS networks, as JSON.",
    )
    parser.add_argument("--scale", default="paper", choices=scales, help="whose model config to count")
    parser.add_argument(
        "--state-dim", type=int, help="length of `state` (default: the scale's, else the env's)"
    )
    parser.add_argument(
        "--proprio-dim", type=int, help="length of `proprio` (default: the scale's, else the env's)"
    )
    parser.set_defaults(func=params)


def _add_pretrain_parser(subparsers: argparse._SubParsersAction) -> None:
    """`alter pretrain`: train the base diffusion policy on single-arm demos."""
    parser = subparsers.add_parser(
        "pretrain",
        help="train the base diffusion policy on single-arm demos",
        description="Train the base diffusion policy on single-arm demonstrations into a run folder of "
        "checkpoints; rerun after an interruption, it resumes where it stopped.",
    )
    parser.add_argument("--data", nargs="+", required=True, metavar="FILE.hdf5", help="demo files")
    parser.add_argument("--out", required=True, metavar="DIR", help="the run folder")
    add_scale_arguments(parser)
    parser.add_argument("--steps", type=int, help="override train.steps")
    parser.add_argument("--batch-size", type=int, help="override train.batch_size")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (Snakemake passes {threads})")
    parser.add_argument("--seed", type=int, default=0)
    add_device_argument(parser, "auto", "training")
    add_restart_flag(parser)
    parser.set_defaults(func=pretrain)


def _add_evaluate_parser(subparsers: argparse._SubParsersAction) -> None:
    """`alter evaluate`: run an evaluation panel of a policy."""
    parser = subparsers.add_parser(
        "evaluate",
        help="run an evaluation panel of a policy (JSON)",
        description="Run a policy (base, ALTER, FS, FT-mixed or FT-multi) on a seeded panel of episodes "
        "of a task and write its successes and sub-goals as JSON; the same seed gives every method the "
        "same episodes.",
    )
    parser.add_argument(
        "--policy", required=True, metavar="DIR", help="checkpoint folder or .safetensors file"
    )
    parser.add_argument("--task", required=True, choices=TASKS)
    add_protocol_scale(parser, "the panel's episodes, seed, groups, workers, robot and cap (with --panel)")
    parser.add_argument(
        "--panel", choices=list(PANELS), help="which of the scale's panels (the panels section of its config)"
    )
    parser.add_argument(
        "--partner", choices=list(CEILING_PARTNERS),
        help="--panel ceiling: which of its panels (sets --expert-agents and --hide-partner-objects)",
    )  # fmt: skip
    parser.add_argument("--episodes", type=int, help="episodes in the panel (required without --panel)")
    parser.add_argument(
        "--seed", type=int, help="panel seed: the same panel for every method (required without --panel)"
    )
    parser.add_argument("--out", required=True, metavar="FILE.json")
    parser.add_argument("--workers", type=int, help="parallel episode processes (default: 1)")
    parser.add_argument("--threads-per-worker", type=int, default=1, help="torch threads of each worker")
    parser.add_argument(
        "--batch-episodes", type=int,
        help="run fixed groups of K episodes in lockstep, one batched policy call per round (default: 1, "
        "one at a time)",
    )  # fmt: skip
    parser.add_argument("--robot", choices=ROBOTS, help=f"the arm model (default: {ROBOT})")
    parser.add_argument("--sampler", choices=("heun", "euler"), help="override the checkpoint's eval.sampler")
    parser.add_argument("--sampler-steps", type=int, help="override eval.steps")
    parser.add_argument("--replan-every", type=int, help="override eval.replan_every")
    parser.add_argument("--noise-scale", type=float, help="override eval.noise_scale (sampler temperature)")
    parser.add_argument("--max-steps", type=int, help="override the episode cap")
    add_device_argument(parser, "cpu", "the policy (in this process and in every worker)")
    parser.add_argument(
        "--expert-agents",
        type=int,
        nargs="+",
        metavar="AGENT",
        help="agents driven by the task's scripted expert instead of the policy (the ceiling diagnostic: "
        "e.g. --expert-agents 1 puts the policy on robot 0 beside a scripted robot 1)",
    )
    parser.add_argument(
        "--hide-partner-objects",
        type=int,
        nargs="+",
        metavar="AGENT",
        help="two-arm task, a diagnostic: these policy agents see their state (and camera image) without the "
        "partner's objects, as in their source scene (robot 0 without sponge and dirt, robot 1 without tray "
        "and pads)",
    )
    parser.set_defaults(func=evaluate)


def _add_bench_caps_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench caps`: success against the episode cap, from panels run at a long cap."""
    parser = bench.add_parser(
        "caps",
        help="success against the episode cap, from panels run at a long cap",
        description="Re-read evaluation panels run at a long episode cap and count the successes each "
        "shorter cap would have kept, as JSON.",
    )
    parser.add_argument(
        "--panels", nargs="+", required=True, metavar="PANEL.json", help="alter evaluate outputs"
    )
    parser.add_argument("--caps", nargs="+", type=int, default=[450, 600, 900, 1200, 1500, 1800],
                        help="episode caps in steps, none above the panels' own")  # fmt: skip
    parser.add_argument("--out", default="results/bench/caps.json")
    parser.set_defaults(func=bench_caps)


def _add_bench_loss_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench loss`: the denoising loss of policies on an episode file's rows."""
    parser = bench.add_parser(
        "loss",
        help="the denoising objective of policies on an episode file's rows (training fit, held-out demos)",
        description="Compute policies' denoising loss on the rows of an episode file, per agent: their fit "
        "to the training demos, or to held-out ones, as JSON.",
    )
    parser.add_argument(
        "--policies", nargs="+", required=True, metavar="DIR", help="policy checkpoints, any kind"
    )
    parser.add_argument(
        "--data", required=True, metavar="FILE.hdf5", help="demos, replay or held-out episodes"
    )
    parser.add_argument("--episodes", type=int, required=True, help="the first N episodes of the file")
    parser.add_argument("--scale", default="default", help="whose train.p_mean / p_std draw the noise levels")
    parser.add_argument("--hide-partner-objects", action="store_true",
                        help="also with each two-arm agent's partner objects hidden (as its source scene)")  # fmt: skip
    parser.add_argument("--by-phase", action="store_true",
                        help="also split each two-arm agent's loss by the phase its row's state shows "
                        "(alter.diagnostics.COLLAB_PHASES: the tray's hold, the wipe)")  # fmt: skip
    parser.add_argument(
        "--batches",
        type=int,
        default=24,
        help="fixed batches per agent: the same rows and noise for every policy",
    )
    parser.add_argument("--rows", type=int, default=64, help="rows per batch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/bench/loss.json")
    parser.set_defaults(func=bench_loss)


def _add_bench_policy_parser(bench: argparse._SubParsersAction, scales: list[str]) -> None:
    """`alter bench policy`: training samples/s and inference ms of the diffusion policy."""
    parser = bench.add_parser(
        "policy",
        help="training samples/s and inference ms of the diffusion policy",
        description="Time the diffusion policy per scale on this machine: training samples per second and "
        "inference milliseconds per action chunk, of the base and with ALTER heads, as JSON.",
    )
    parser.add_argument("--out", default="results/bench/policy.json")
    parser.add_argument("--scales", nargs="+", default=["default", "paper"], choices=scales)
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--repeats", type=int, default=3, help="runs per scale; every figure is their median")
    parser.add_argument("--default-steps", type=int, default=30, help="timed training steps at default size")
    parser.add_argument("--paper-steps", type=int, default=3, help="timed training steps at paper size")
    parser.add_argument("--paper-batch", type=int, default=16, help="batch at paper size (CPU)")
    parser.add_argument(
        "--head-sizes", nargs="*", default=[SIZES[0], SIZES[-1]], choices=list(SIZES),
        help="also time ALTER with a coordination head of these sizes (none: base only)",
    )  # fmt: skip
    parser.set_defaults(func=bench_policy)


def _add_bench_loader_parser(bench: argparse._SubParsersAction, scales: list[str]) -> None:
    """`alter bench loader`: samples/s of the training data path."""
    parser = bench.add_parser(
        "loader",
        help="samples/s of the training data path (chunk sampling, tensors, pinned memory, prefetch)",
        description="Time the training data path on synthetic episodes of a scale's observation shapes "
        "(the paper's 128 x 128 RGB chunks by default): chunk sampling, tensors and the copy to the device, "
        "in the loop's thread and with its background prefetch thread, with pinned memory on a GPU, as "
        "JSON. It must outpace the GPU training rate that `alter bench gpu-check` measures.",
    )
    parser.add_argument("--scale", default="paper", choices=scales, help="whose observation shapes")
    parser.add_argument("--batch", type=int, default=256, help="samples per batch")
    parser.add_argument("--batches", type=int, default=100, help="timed batches per path")
    parser.add_argument(
        "--episodes", type=int, default=8,
        help="synthetic episodes held in memory (the paper's 400 demos of ~1,000 steps hold ~20 GB of RGB: "
        "more episodes measure gathers that miss the caches)",
    )  # fmt: skip
    parser.add_argument("--length", type=int, default=100, help="steps per synthetic episode")
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    add_device_argument(parser, "cpu", "the batches are copied to")
    parser.add_argument(
        "--gpu-rates", default="results/bench/gpu.json", metavar="FILE.json",
        help="`alter bench gpu-check` output: compare with its training rate, when the file exists",
    )  # fmt: skip
    parser.add_argument("--out", default="results/bench/loader.json")
    parser.set_defaults(func=bench_loader)


def register(subparsers: argparse._SubParsersAction) -> None:
    from alter.config import SCALES

    scales = list(SCALES)
    _add_params_parser(subparsers, scales)
    _add_pretrain_parser(subparsers)
    _add_evaluate_parser(subparsers)
    bench = bench_group(subparsers)
    _add_bench_caps_parser(bench)
    _add_bench_loss_parser(bench)
    _add_bench_policy_parser(bench, scales)
    _add_bench_loader_parser(bench, scales)
