"""`alter bench episode-ends`, `plan-consistency`, `denoiser-fit`, `action-noise`, `probe` (diagnostics of
policies and demos, alter.diagnostics) and `eval-scaling`, `panel-profile`, `gpu-estimate` (what the study costs to
compute, alter.cost), each writing JSON under results/bench."""

import argparse
import json
import sys

from alter.commands import SOURCE_TASKS, TASKS, bench_group
from alter.study import COLLAB_TASK, PLACE_RETURN


def _write(out: str, report: dict) -> None:
    from alter.io import write_json_atomic
    from alter.provenance import package_versions

    write_json_atomic(out, report | {"versions": package_versions()})
    print(f"wrote {out}", file=sys.stderr)


def _threads(count: int) -> None:
    import torch

    torch.set_num_threads(count)


def bench_ends(args: argparse.Namespace) -> int:
    from alter.diagnostics import EXPERT_SETTINGS, episode_ends

    _threads(args.threads)
    noise = {key: getattr(args, key) for key in EXPERT_SETTINGS} if args.expert else None
    report = episode_ends(args.task, args.episodes, args.seed, args.policy, noise, args.max_steps)
    _write(args.out or f"results/bench/episode_ends_{args.task}.json", report)
    print(json.dumps({k: report[k] for k in ("task", "episodes", "successes", "ends", "wall_s")}))
    return 0


def bench_plans(args: argparse.Namespace) -> int:
    from alter.diagnostics import plan_consistency

    _threads(args.threads)
    report = plan_consistency(args.policy, args.data, args.episodes, args.seed)
    _write(args.out, report)
    for k, v in report["z_squared_gap_by_offset_and_dim"].items():
        mean = report["z_squared_gap_by_offset"][k]
        print(f"offset {int(k):2d}: mean squared z gap {mean:.3f}  per dim {[round(x, 2) for x in v]}")
    return 0


def bench_denoiser(args: argparse.Namespace) -> int:
    from alter.diagnostics import denoiser_fit

    _threads(args.threads)
    report = denoiser_fit(args.policy, args.data, args.rows, args.sigmas)
    _write(args.out, report)
    print(f"one-step mse {report['one_step_mse']}; sampled chunk mse {report['sampled_chunk_mse']:.3f} "
          f"(first action {report['sampled_first_action_mse']:.3f}; "
          f"action variance {report['action_variance']:.3f})")  # fmt: skip
    return 0


def bench_probe(args: argparse.Namespace) -> int:
    from alter.checkpoints import load_policy
    from alter.diagnostics import state_probe
    from alter.errors import AlterError
    from alter.io import read_json

    named = {}
    for item in args.policies:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise AlterError(
                f"--policies {item}: expected NAME=DIR, e.g. ALTER=results/default/models/ALTER/L/60"
            )
        named[name] = path
    _threads(args.threads)
    panel = read_json(args.panel, "give a report of `alter evaluate --task place_wipe`")
    rollout = args.rollout or panel.get("policy_path")
    policies = {name: load_policy(path) for name, path in named.items()}
    report = state_probe(panel, args.episode, args.times, policies, load_policy(rollout), args.agent,
                         args.samples, args.seed)  # fmt: skip
    _write(args.out, report | {"panel": str(args.panel), "rollout": str(rollout), "policy_paths": named})
    print(
        f"episode {args.episode} replayed with {rollout}: success {report['success']}, {report['length']} steps"
    )
    for row in report["rows"]:
        cells = " | ".join(
            f"{name}{'' if view == 'full' else ' hidden'} {c['toward_mean']:+.2f} g {c['gripper_mean']:+.2f}"
            for name, views in row["policies"].items()
            for view, c in views.items()
        )
        print(f"t {row['t']:4d}, {row['grasp_distance_cm']:4.1f} cm from the grasp point: {cells}")
    return 0


def bench_noise(args: argparse.Namespace) -> int:
    from alter.diagnostics import action_noise_closed_loop, action_noise_open_loop

    if args.demos:
        report = action_noise_open_loop(args.demos, args.episodes, args.sigmas)
    else:
        report = action_noise_closed_loop(
            args.expert, args.episodes, args.sigmas, args.correlation, args.precise_noise, args.seed
        )
    _write(args.out, report)
    for sigma, result in report["results"].items():
        print(f"{report['task']}: sigma={sigma}: {result['successes']}/{result['episodes']} succeed "
              f"{report['mode'].replace('_', ' ')}")  # fmt: skip
    return 0


def bench_eval_scaling(args: argparse.Namespace) -> int:
    from alter.cost import eval_scaling

    report = eval_scaling(args.policy, args.task, args.episodes, args.seed, args.workers, args.repeats,
                          args.batch_episodes, args.max_steps, args.jobs, args.scale)  # fmt: skip
    _write(args.out, report)
    for key, value in report["speedup"].items():
        print(f"speed-up of {key} over {next(iter(report['runs']))} (per panel): {value:.2f}x")
    return 0


def bench_panel_profile(args: argparse.Namespace) -> int:
    from alter.cost import panel_profile

    report = panel_profile(args.policy, args.task, args.episodes, args.seed, args.batch_episodes,
                           args.max_steps, args.scale, sampler=args.sampler, onednn=args.onednn,
                           sampler_steps=args.sampler_steps)  # fmt: skip
    _write(args.out, report)
    print(f"{report['env_steps']} env steps in {report['wall_s']:.1f} s ({report['panel_steps_per_s']:.0f}/s): "
          f"policy {report['policy_share']:.0%} ({report['policy_calls']} calls, {report['ms_per_act_call']:.1f} ms "
          f"each), env step {report['panel_over_env_rate']:.0%}, other "
          f"{report['other_s'] / report['wall_s']:.0%}")  # fmt: skip
    return 0


def bench_gpu(args: argparse.Namespace) -> int:
    from pathlib import Path

    from alter.cost import gpu_estimate
    from alter.errors import AlterError
    from alter.gpu_check import DEFAULT_RATES, measured_rates

    _threads(args.threads)
    # the measured rates where there are some: --rates FILE (its refusal an error), else the default
    # file when it exists and fits (else, said in the report, the assumed --tflops)
    path, rates, note = args.rates if args.rates is not None else DEFAULT_RATES, None, None
    if path and Path(path).exists():
        try:
            rates = measured_rates(path, args.scale)
        except AlterError as error:
            if args.rates is not None:
                raise
            note = f"{error}: used --tflops"
    elif args.rates:
        raise AlterError(f"--rates {args.rates}: no such file; run `make gpu-check` on a GPU first")
    report = gpu_estimate(args.scale, args.tflops, args.batch, rates)
    if note:
        report["throughput"]["note"] = note
    _write(args.out, report)
    print(f"throughput: {report['throughput']}", file=sys.stderr)
    shown = ("train_flops_per_sample", "training_gpu_hours", "episodes")
    print(json.dumps({k: report[k] for k in shown}, indent=2))
    return 0


def bench_gpu_check(args: argparse.Namespace) -> int:
    from alter.gpu_check import gpu_check

    if args.threads:
        _threads(args.threads)
    report = gpu_check(
        args.scale, args.device, args.quick, args.warmup, args.timed, args.latency_repeats,
        args.panel_episodes, args.panel_cap, log=lambda line: print(line, file=sys.stderr),
    )  # fmt: skip
    _write(args.out, report)
    peak = report["peak_memory_bytes"]
    print(f"gpu-check on {report['gpu'] or report['device']} in {report['wall_s']:.0f} s"
          + (f", peak GPU memory {peak / 2**30:.1f} GiB" if peak is not None else ""))  # fmt: skip
    return 0


def _add_panel(parser: argparse.ArgumentParser, task: str, episodes: int, seed: int) -> None:
    """The arguments of a timed evaluation panel: policy, task, episodes, seed, cap and whose cap."""
    from alter.config import SCALES

    parser.add_argument("--policy", required=True, metavar="DIR", help="policy folder or .safetensors")
    parser.add_argument("--task", default=task, choices=TASKS)
    parser.add_argument("--episodes", type=int, default=episodes)
    parser.add_argument("--seed", type=int, default=seed, help="panel seed")
    parser.add_argument("--max-steps", type=int, help="episode cap (default: the scale's sim.max_steps)")
    parser.add_argument("--scale", default="default", choices=list(SCALES), help="whose sim.max_steps")


def _add_threads(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--threads", type=int, default=1, help="torch threads")


def _add_episode_ends_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench episode-ends`: how a policy's (or the expert's) source-task episodes end."""
    parser = bench.add_parser(
        "episode-ends",
        help="how a policy's (or the expert's) source-task episodes end: final pose, sub-goal steps",
        description="Roll out the episodes of `alter evaluate --episodes N --seed S` one at a time, replay "
        "each state by state, and record where the task's object ends (position, tilt, still held) and when "
        "each sub-goal was first reached; failures are counted by how they end (alter.diagnostics.ENDS).\n"
        "With --expert the scripted expert runs the same episodes with the demos' noise settings.",
    )
    who = parser.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", metavar="DIR", help="policy folder or .safetensors")
    who.add_argument("--expert", action="store_true", help="the scripted expert, with the noise below")
    parser.add_argument("--action-noise", type=float, default=0.0, help="expert only (as `alter demos`)")
    parser.add_argument("--noise-correlation", type=float, default=0.0, help="expert only")
    parser.add_argument("--gripper-noise", type=float, default=0.0, help="expert only")
    parser.add_argument("--precise-noise", type=float, default=1.0, help="expert only")
    parser.add_argument(
        "--recoveries", type=int, default=0, help="expert only, wipe_return: pick a lost sponge up again"
    )
    parser.add_argument("--task", required=True, choices=SOURCE_TASKS)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=101, help="panel seed (as `alter evaluate --seed`)")
    parser.add_argument("--max-steps", type=int, help="episode cap (as `alter evaluate --max-steps`)")
    _add_threads(parser)
    parser.add_argument("--out", help="the JSON to write (default: results/bench/episode_ends_TASK.json)")
    parser.set_defaults(func=bench_ends)


def _add_plan_consistency_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench plan-consistency`: executed actions in a policy's rollouts against its fresh plans."""
    parser = bench.add_parser(
        "plan-consistency",
        help="a policy's executed actions in its rollouts against its own fresh plans",
        description="At every step of a rollout file of `alter distill`, compare the executed action (k "
        "steps into its plan) with the first action of a fresh plan from the recorded observation, in "
        "z-scored units, per plan offset k and action dimension: a gap that grows with k means the "
        "open-loop part of each chunk drifts from the closed-loop policy.",
    )
    parser.add_argument("--policy", required=True, metavar="DIR", help="policy folder or .safetensors")
    parser.add_argument(
        "--data", required=True, metavar="FILE.hdf5", help="a rollout file of `alter distill`"
    )
    parser.add_argument("--episodes", type=int, default=4, help="the first N episodes of the file")
    parser.add_argument("--seed", type=int, default=0, help="sampler noise")
    _add_threads(parser)
    parser.add_argument("--out", default="results/bench/plan_consistency.json")
    parser.set_defaults(func=bench_plans)


def _add_denoiser_fit_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench denoiser-fit`: one-step denoising against sampled-chunk error."""
    parser = bench.add_parser(
        "denoiser-fit",
        help="does a policy use its observation? one-step denoising vs sampled-chunk error",
        description="On one batch of training chunks (z-scored actions), the mean squared error of the "
        "denoiser at fixed noise levels and of chunks sampled from pure noise: a small error at large "
        "sigma and of the sampled chunks (not ~2x the action variance) shows the observation is used.",
    )
    parser.add_argument("--policy", required=True, metavar="DIR", help="policy folder or .safetensors")
    parser.add_argument("--data", nargs="+", required=True, metavar="FILE.hdf5", help="episode files")
    parser.add_argument("--rows", type=int, default=256, help="chunks in the batch")
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.05, 0.2, 1.0, 3.0, 10.0, 50.0])
    _add_threads(parser)
    parser.add_argument("--out", default="results/bench/denoiser_fit.json")
    parser.set_defaults(func=bench_denoiser)


def _add_probe_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench probe`: what policies do at the states of one two-arm panel episode."""
    parser = bench.add_parser(
        "probe",
        help="at the states of one two-arm panel episode, what each policy's chunks do",
        description="Replay one episode of a two-arm coordination panel (its seeds and sampler noise, with "
        "the panel's own policy or --rollout) and, at the given steps, sample chunks of each named policy "
        "on one agent's observation, with and without its partner's objects in view: the speed toward "
        "its own grasp point and the gripper command, as JSON.",
    )
    parser.add_argument(
        "--panel", required=True, metavar="PANEL.json", help="an `alter evaluate` report of place_wipe"
    )
    parser.add_argument("--episode", type=int, required=True, help="index of the episode in the panel")
    parser.add_argument("--times", type=int, nargs="+", required=True, help="steps of the episode to probe")
    parser.add_argument("--policies", nargs="+", required=True, metavar="NAME=DIR", help="the policies asked")
    parser.add_argument(
        "--rollout", metavar="DIR", help="the policy that replays the episode (default: the panel's)"
    )
    parser.add_argument(
        "--agent", type=int, choices=(0, 1), default=0, help="0: the tray arm, 1: the sponge arm"
    )
    parser.add_argument("--samples", type=int, default=32, help="chunks per policy and state")
    parser.add_argument("--seed", type=int, default=7, help="their sampler noise")
    _add_threads(parser)
    parser.add_argument("--out", default="results/bench/probe.json")
    parser.set_defaults(func=bench_probe)


def _add_action_noise_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench action-noise`: expert episodes under Gaussian action noise."""
    parser = bench.add_parser(
        "action-noise",
        help="how precise must a policy be? expert episodes under Gaussian action noise",
        description="Open loop (--demos): replay stored noise-free expert demos with i.i.d. noise N(0, "
        "sigma^2) on every action, an upper bound for a policy with per-step errors of that size. Closed "
        "loop (--expert TASK): the scripted expert reacts while the noise perturbs what is executed, as "
        "`alter demos --action-noise` collects demos; its success rate is the share of attempts kept.",
    )
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--demos", metavar="FILE.hdf5", help="stored noise-free expert demos (open loop)")
    source.add_argument("--expert", choices=TASKS, help="run the scripted expert on this task (closed loop)")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.02, 0.05])
    parser.add_argument("--correlation", type=float, default=0.0, help="AR(1) coefficient (closed loop)")
    parser.add_argument(
        "--precise-noise", type=float, default=1.0, help="noise factor in the precise phases (closed loop)"
    )
    parser.add_argument("--seed", type=int, default=7, help="episode seeds (closed loop)")
    parser.add_argument("--out", default="results/bench/action_noise.json")
    parser.set_defaults(func=bench_noise)


def _add_eval_scaling_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench eval-scaling`: a panel's wall time against workers, batched episodes and jobs."""
    parser = bench.add_parser(
        "eval-scaling",
        help="wall time of an evaluation panel against worker processes, batched episodes and jobs",
        description="Run fresh evaluation panels (alter.panels.evaluate_panel, one torch thread per worker, "
        "as the DAG's eval rules) and report the median wall time per worker count and batch size and the "
        "speed-up over the first (the median of each round's own ratio: the settings take turns in every "
        "round); the successes must not depend on the worker count. --jobs 1 2 times one panel against two "
        "one-process copies at once (as Snakemake runs two evaluation jobs). Run it on idle cores.",
    )
    _add_panel(parser, PLACE_RETURN, episodes=8, seed=101)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="worker counts to time")
    parser.add_argument("--repeats", type=int, default=3, help="runs per setting; the median is reported")
    parser.add_argument("--batch-episodes", type=int, nargs="+", default=[1], help="episodes in lockstep")
    parser.add_argument("--jobs", type=int, nargs="+", default=[1],
                        help="copies of the panel run at once (one process each), one setting per value")  # fmt: skip
    parser.add_argument("--out", default="results/bench/eval_scaling.json")
    parser.set_defaults(func=bench_eval_scaling)


def _add_panel_profile_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench panel-profile`: where an evaluation panel's wall time goes."""
    parser = bench.add_parser(
        "panel-profile",
        help="where an evaluation panel's wall time goes: the policy's act calls, the env's steps, the rest",
        description="Run one fresh panel in this process (alter.panels.evaluate_panel, one torch thread, "
        "as the DAG's eval jobs) with the policy's act and every env's step timed, and report the panel's "
        "env steps per second, the policy's share of the wall time and the env's (panel_over_env_rate: "
        "the panel's rate over the env's own rate inside it). Run it on idle cores.",
    )
    _add_panel(parser, COLLAB_TASK, episodes=16, seed=301)
    parser.add_argument("--batch-episodes", type=int, default=16, help="episodes in lockstep")
    parser.add_argument(
        "--sampler",
        choices=("heun", "euler"),
        help="override the checkpoint's eval.sampler (a lever: Euler makes one denoiser call per step)",
    )
    parser.add_argument(
        "--sampler-steps",
        type=int,
        help="override the checkpoint's eval.steps (a lever: fewer denoiser calls)",
    )
    parser.add_argument(
        "--onednn",
        action="store_true",
        help="compute the policy's linear layers with oneDNN instead of torch's default CPU product "
        "(a lever: other rounding, so other episodes)",
    )
    parser.add_argument("--out", default="results/bench/panel_profile.json")
    parser.set_defaults(func=bench_panel_profile)


def _add_gpu_estimate_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench gpu-estimate`: GPU-hours of a scale's training, from counted FLOPs."""
    from alter.config import SCALES

    parser = bench.add_parser(
        "gpu-estimate",
        help="GPU-hours of a scale's training, estimated from counted FLOPs",
        description="Count the FLOPs of one training step per sample (forward + backward) of each method's "
        "real network at a scale and of one action chunk at inference, and multiply by the runs of the "
        "scale's `adapt` section (alter.study.scale_runs), their steps and batches, at an assumed sustained "
        "throughput. Simulation and rendering run on CPUs: their episodes are counted, not timed.",
    )
    parser.add_argument("--scale", default="paper", choices=list(SCALES), help="whose models and runs")
    parser.add_argument(
        "--tflops", type=float, default=100.0,
        help="assumed sustained TFLOP/s per GPU, where no measured rates are given",
    )  # fmt: skip
    parser.add_argument(
        "--rates", metavar="GPU.json",
        help="`alter bench gpu-check` output: its measured training rates replace --tflops (default: "
        "results/bench/gpu.json when it exists and is of this scale; '' uses --tflops anyway)",
    )  # fmt: skip
    parser.add_argument(
        "--batch", type=int, default=2, help="samples in the counted step (FLOPs scale linearly)"
    )
    _add_threads(parser)
    parser.add_argument("--out", default="results/bench/gpu_estimate.json")
    parser.set_defaults(func=bench_gpu)


def _add_gpu_check_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench gpu-check`: the one prepared GPU measurement (`make gpu-check`)."""
    from alter.commands import add_device_argument
    from alter.config import SCALES

    parser = bench.add_parser(
        "gpu-check",
        help="the prepared GPU check: training steps/s, chunk latency, a short panel, peak memory",
        description="On synthetic data and a freshly initialised policy of the scale's model: training steps/s "
        "of the base, ALTER-L and FS-L at the scale's batches (warm-up steps, then timed ones), action-chunk "
        "latency of the base and ALTER-L with the scale's sampler, one short two-arm panel, and peak GPU "
        "memory, as JSON (alter.gpu_check; `make gpu-check`, minutes on one GPU). `alter bench gpu-estimate` "
        "reads its rates. --quick runs the same path in seconds on a CPU (small batches, not the scale's).",
    )
    parser.add_argument(
        "--scale", default="paper", choices=list(SCALES), help="whose model, batches, sampler"
    )
    add_device_argument(parser, "auto", "the policy")
    parser.add_argument(
        "--quick", action="store_true", help="batches of 8, 1 + 2 steps, a 2-episode 20-step panel"
    )
    parser.add_argument("--warmup", type=int, default=5, help="untimed training steps first")
    parser.add_argument("--timed", type=int, default=20, help="timed training steps")
    parser.add_argument("--latency-repeats", type=int, default=10, help="timed act() calls per latency")
    parser.add_argument("--panel-episodes", type=int, default=4, help="episodes of the panel, in lockstep")
    parser.add_argument("--panel-cap", type=int, default=150, help="steps per panel episode")
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    parser.add_argument("--out", default="results/bench/gpu.json")
    parser.set_defaults(func=bench_gpu_check)


def bench_summary(args: argparse.Namespace) -> int:
    """The throughput targets from the benchmark files in --dir (alter.report.bench), as Markdown."""
    from alter.errors import AlterError
    from alter.io import write_text_atomic
    from alter.report.bench import bench_targets, targets_markdown

    rows = bench_targets(args.dir)
    if not rows:
        raise AlterError(f"{args.dir}: holds none of the benchmark files; run `make bench` first")
    table = targets_markdown(rows)
    print(table, end="")
    if args.out:
        write_text_atomic(args.out, table)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _add_summary_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench summary`: the throughput targets, read from the files `make bench` writes."""
    parser = bench.add_parser(
        "summary",
        help="the throughput targets (met or not) from the benchmark files of `make bench`",
        description="Read the benchmark files in --dir (sim.json, panel_profile_base.json, "
        "panel_profile_alter.json, policy.json, adapt.json, eval_scaling.json) and "
        "print each throughput target, its measured ratio and whether it is met, as a Markdown table; a "
        "missing file leaves its rows out.",
    )
    parser.add_argument("--dir", default="results/bench", help="where the benchmark files are")
    parser.add_argument("--out", help="also write the table here (Markdown)")
    parser.set_defaults(func=bench_summary)


def register(subparsers: argparse._SubParsersAction) -> None:
    bench = bench_group(subparsers)
    _add_episode_ends_parser(bench)
    _add_plan_consistency_parser(bench)
    _add_denoiser_fit_parser(bench)
    _add_action_noise_parser(bench)
    _add_probe_parser(bench)
    _add_eval_scaling_parser(bench)
    _add_panel_profile_parser(bench)
    _add_gpu_estimate_parser(bench)
    _add_gpu_check_parser(bench)
    _add_summary_parser(bench)
