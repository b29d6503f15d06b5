"""`alter adapt`, `alter distill`, `alter select`, `alter bench adapt`: ALTER and its baselines.

    alter distill --policy BASE --task place_return --episodes 30 --seed 4000 --out replay_place.hdf5
    alter adapt --method ALTER --base BASE --collab collab.hdf5 --budget 20 --replay replay_*.hdf5 --out RUN
    alter select --run RUN --episodes 40 --seed 1000 --out RUN/selection.json --export RUN/selected

Adaptation settings per scale come from the `adapt` section of workflow/config/SCALE.yaml
(workflow/schemas/adapt.schema.yaml; alter.methods.AdaptConfig).
"""

import argparse
import json
import sys

from alter.commands import (
    COLLAB_TASK,
    METHOD_NAMES,
    PRIMARY_SIZE,
    ROBOT,
    ROBOTS,
    SIZES,
    SOURCE_TASKS,
    TASKS,
    add_device_argument,
    add_protocol_scale,
    add_restart_flag,
    add_scale_arguments,
    bench_group,
    fill_from_scale,
)


def adapt(args: argparse.Namespace) -> int:
    from alter.devices import resolve_device
    from alter.errors import AlterError
    from alter.methods import adapt as run_adapt
    from alter.methods import get_method

    device = resolve_device(args.device)  # before any work: --device cuda without CUDA fails at once
    if args.steps is not None and args.steps < 1:
        raise AlterError(f"--steps {args.steps}: must be at least 1")
    method = get_method(args.method)
    if args.hold_base_on_replay and not (args.tune_base_encoder or method.tunes_base_encoding):
        raise AlterError(
            "--hold-base-on-replay: add --tune-base-encoder (without it the base's encoding is frozen)"
        )
    replay, ignored = args.replay or [], ""
    if replay and not method.uses_replay:  # said with the result: an error would be the only line
        ignored = f" ({method.name} trains on the two-arm demos only: ignored --replay {' '.join(replay)})"
        replay = []
    result = run_adapt(
        method.name,
        args.base,
        args.collab,
        args.budget,
        replay,
        args.out,
        scale=args.scale,
        size=args.size,
        steps=args.steps,
        seed=args.seed,
        threads=args.threads,
        device=device,
        restart_changed=args.restart_changed,
        tune_base_encoder=args.tune_base_encoder,
        hold_base_on_replay=args.hold_base_on_replay,
        overrides=args.override,
    )
    print(f"adapted {method.name} -> {args.out}: {result.step} steps, final loss {result.final_loss:.4f}, "
          f"{result.samples_per_s:.0f} samples/s{ignored}")  # fmt: skip
    return 0


def resolve_distill(args: argparse.Namespace) -> None:
    """Fill `alter distill`'s unset options from --scale (alter.config.replay_options), then the
    plain defaults."""
    from alter.config import replay_options
    from alter.replay import DISTILL_MAX_ATTEMPTS

    fallbacks = {"workers": 1, "max_attempts": DISTILL_MAX_ATTEMPTS, "robot": ROBOT,
                 "keep_failed": False, "fallback_failed": False}  # fmt: skip
    fill_from_scale(args, lambda config: replay_options(config, args.task), fallbacks, ("episodes", "seed"))


def distill(args: argparse.Namespace) -> int:
    from alter.devices import resolve_device
    from alter.logs import stage
    from alter.replay import distill_replay
    from alter.rollout import device_policy_loader

    device = resolve_device(args.device)
    resolve_distill(args)

    with stage(f"distill {args.task}: {args.episodes} rollouts of {args.policy} -> {args.out}"):
        summary = distill_replay(
            args.policy,
            args.task,
            args.episodes,
            args.seed,
            args.out,
            keep_failed=args.keep_failed,
            workers=args.workers,
            max_attempts=args.max_attempts,
            fallback_failed=args.fallback_failed,
            robot=args.robot,
            max_steps=args.max_steps,
            load_policy=device_policy_loader(device),
        )
    kind = "" if args.keep_failed or summary["kept_failed"] else "successful "
    print(f"wrote {args.episodes} {kind}{args.task} rollouts to {args.out} ({summary['kept_failed']} failed kept); "
          f"rollout success rate {summary['successes']}/{summary['attempts']} = {summary['success_rate']:.1%}")  # fmt: skip
    json.dump(summary["per_mode"], sys.stdout, indent=2, sort_keys=True)
    print()
    return 0


def resolve_select(args: argparse.Namespace) -> None:
    """Fill `alter select`'s unset options from --scale's selection panel (alter.config.panel_options),
    then the plain defaults."""
    from alter.config import panel_options

    fill_from_scale(args, lambda config: panel_options(config, "selection", args.task),
                    {"workers": 1, "batch_episodes": 1, "robot": ROBOT}, ("episodes", "seed"))  # fmt: skip


def select(args: argparse.Namespace) -> int:
    from alter.checkpoints import export_policy, load_policy
    from alter.devices import resolve_device
    from alter.rollout import device_policy_loader
    from alter.selection import select_checkpoint

    device = resolve_device(args.device)
    resolve_select(args)

    sampling = None
    if args.max_steps is not None or args.sampler_steps is not None:
        from pathlib import Path

        first = sorted(Path(args.run, "checkpoints").glob("ema_*.safetensors"))
        if first:
            sampling = load_policy(first[0]).eval_config
            changes = {"max_steps": args.max_steps, "steps": args.sampler_steps}
            sampling = sampling.replace(**{k: v for k, v in changes.items() if v is not None})
    selection = select_checkpoint(
        args.run,
        args.episodes,
        args.seed,
        out=None,
        task=args.task,
        workers=args.workers,
        sampling=sampling,
        robot=args.robot,
        batch_episodes=args.batch_episodes,
        load_policy=device_policy_loader(device),
    )
    chosen = selection["chosen"]
    if args.export:
        export_policy(chosen["path"], args.export, {"selected": {k: v for k, v in selection.items()
                                                                 if k != "checkpoints"}})  # fmt: skip
        selection["export"] = str(args.export)
    from alter.io import write_json_atomic

    write_json_atomic(args.out, selection)
    for entry in selection["checkpoints"]:
        print(f"step {entry['step']:>7d}: {entry['successes']}/{args.episodes}")
    print(f"chose step {chosen['step']} ({chosen['success_rate']:.1%}) -> {args.out}"
          + (f"; exported to {args.export}" if args.export else ""))  # fmt: skip
    return 0


def bench_adapt(args: argparse.Namespace) -> int:
    from alter.benchmarks import benchmark_methods
    from alter.io import write_json_atomic

    report = benchmark_methods(
        args.scale, args.methods, args.size, args.steps, threads=args.threads, rounds=args.rounds
    )
    for name, entry in report["methods"].items():
        print(f"{name}: {entry['trainable']:,} trainable / {entry['total']:,} parameters, "
              f"{entry['samples_per_s']:.0f} samples/s at batch {entry['batch']} ({entry['s_per_step']:.3f} s/step)")  # fmt: skip
    write_json_atomic(args.out, report)
    print(f"wrote {args.out}")
    return 0


def _add_adapt_parser(subparsers: argparse._SubParsersAction) -> None:
    """`alter adapt`: train ALTER's coordination head or a baseline on a budget of two-arm demos."""
    parser = subparsers.add_parser(
        "adapt",
        help="train ALTER's coordination head or a baseline on a budget",
        description="Adapt the pretrained base to the two-arm task from a budget of two-arm demos: ALTER "
        "trains a coordination head on the frozen base; FS, FT-mixed and FT-multi are the baselines.",
    )
    parser.add_argument("--method", required=True, choices=METHOD_NAMES)
    parser.add_argument(
        "--base", required=True, metavar="DIR", help="the pretrained base policy (alter pretrain)"
    )
    parser.add_argument(
        "--collab", required=True, metavar="FILE.hdf5", help="two-arm demos; the first B are used"
    )
    parser.add_argument(
        "--budget", type=int, required=True, metavar="B", help="two-arm demos (= replay episodes)"
    )
    parser.add_argument("--replay", nargs="+", metavar="FILE.hdf5",
                        help="policy-distilled replay files; B episodes in all, split evenly (ignored by FT-multi)")  # fmt: skip
    parser.add_argument(
        "--size", choices=SIZES, help="head size (ALTER; FS is matched to it); default adapt.size"
    )
    add_scale_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="the run folder")
    parser.add_argument("--steps", type=int, help="override adapt.steps")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (Snakemake passes {threads})")
    parser.add_argument("--seed", type=int, default=0)
    add_device_argument(parser, "auto", "training")
    add_restart_flag(parser)
    parser.add_argument(
        "--tune-base-encoder",
        action="store_true",
        help="ALTER only, a diagnostic variant (not the paper's method): the base's observation tokeniser "
        "and encoder blocks train beside the head (docs/method.md)",
    )
    parser.add_argument(
        "--hold-base-on-replay",
        action="store_true",
        help="with --tune-base-encoder: the replay term penalises D_phi - D_base of the pretrained base "
        "(the tuned encoding's drift too), not Delta only (docs/method.md); --method ALTER-enc is ALTER "
        "with both flags",
    )
    parser.set_defaults(func=adapt)


def _add_distill_parser(subparsers: argparse._SubParsersAction) -> None:
    """`alter distill`: policy-distilled replay, rollouts of the frozen base."""
    parser = subparsers.add_parser(
        "distill",
        help="policy-distilled replay: rollouts of the frozen base -> HDF5",
        description="Roll out the frozen base policy on a single-arm task and store its successful "
        "rollouts as policy-distilled replay (HDF5), which adaptation trains on beside the two-arm demos.",
    )
    parser.add_argument("--policy", required=True, metavar="DIR", help="the frozen base policy")
    parser.add_argument("--task", required=True, choices=SOURCE_TASKS)
    add_protocol_scale(
        parser, "the replay's settings (adapt.replay, the robot, panels.workers, the task's cap)"
    )
    parser.add_argument(
        "--episodes", type=int, metavar="M", help="episodes to keep (required without --scale)"
    )
    parser.add_argument(
        "--seed", type=int, help="slot k's env seeds derive from it and k (required without --scale)"
    )
    parser.add_argument("--out", required=True, metavar="FILE.hdf5", help="written atomically")
    parser.add_argument(
        "--keep-failed", action="store_true", default=None, help="keep every slot's first rollout"
    )
    parser.add_argument("--workers", type=int, help="parallel rollout processes (default: 1)")
    parser.add_argument("--max-attempts", type=int, help="rollouts per slot before giving up (default: 20)")
    parser.add_argument(
        "--fallback-failed",
        action="store_true",
        default=None,
        help="when a slot fails --max-attempts times, keep its last rollout instead of stopping",
    )
    parser.add_argument("--robot", choices=ROBOTS, help=f"the arm model (default: {ROBOT})")
    parser.add_argument("--max-steps", type=int, help="episode cap (default: the env's)")
    add_device_argument(parser, "cpu", "the policy (in this process and in every worker)")
    parser.set_defaults(func=distill)


def _add_select_parser(subparsers: argparse._SubParsersAction) -> None:
    """`alter select`: evaluate every EMA checkpoint of a run and pick the best."""
    parser = subparsers.add_parser(
        "select",
        help="evaluate every EMA checkpoint of a run, pick the best (JSON)",
        description="Evaluate every EMA checkpoint of an adaptation run on a selection panel, write the "
        "scores as JSON and pick the best, optionally exported as a self-contained policy.",
    )
    parser.add_argument("--run", required=True, metavar="DIR", help="an `alter adapt` output folder")
    add_protocol_scale(parser, "the selection panel (episodes, seed, groups, workers, robot, cap)")
    parser.add_argument("--episodes", type=int, metavar="N", help="panel episodes (required without --scale)")
    parser.add_argument("--seed", type=int, help="selection panel seed (required without --scale)")
    parser.add_argument("--out", required=True, metavar="FILE.json")
    parser.add_argument("--export", metavar="DIR", help="write the chosen policy here (self-contained)")
    parser.add_argument("--task", default=COLLAB_TASK, choices=TASKS, help="the selection panel's task")
    parser.add_argument("--workers", type=int, help="parallel episode processes (default: 1)")
    parser.add_argument("--robot", choices=ROBOTS, help=f"the arm model (default: {ROBOT})")
    parser.add_argument("--max-steps", type=int, help="override the episode cap")
    parser.add_argument("--sampler-steps", type=int, help="override eval.steps")
    parser.add_argument(
        "--batch-episodes",
        type=int,
        metavar="K",
        help="episodes run in lockstep per batched policy call (alter evaluate's option; default: 1)",
    )
    add_device_argument(parser, "cpu", "the policy (in this process and in every worker)")
    parser.set_defaults(func=select)


def _add_bench_adapt_parser(bench: argparse._SubParsersAction) -> None:
    """`alter bench adapt`: training samples/s of each adaptation method."""
    from alter.config import SCALES

    parser = bench.add_parser(
        "adapt",
        help="training samples/s of each adaptation method (JSON)",
        description="Time the training of each adaptation method on this machine, in samples per second, "
        "with its trainable and total parameter counts, as JSON.",
    )
    parser.add_argument("--scale", default="default", choices=list(SCALES))
    parser.add_argument("--methods", nargs="+", default=list(METHOD_NAMES), choices=METHOD_NAMES)
    parser.add_argument(
        "--size", default=PRIMARY_SIZE, choices=SIZES, help="ALTER's head size (FS matched to it)"
    )
    parser.add_argument("--steps", type=int, default=20, help="timed steps per method")
    parser.add_argument(
        "--rounds", type=int, default=3, help="rounds in which the methods take turns; medians are reported"
    )
    parser.add_argument("--threads", type=int, default=2, help="torch threads")
    parser.add_argument("--out", default="results/bench/adapt.json")
    parser.set_defaults(func=bench_adapt)


def register(subparsers: argparse._SubParsersAction) -> None:
    _add_adapt_parser(subparsers)
    _add_distill_parser(subparsers)
    _add_select_parser(subparsers)
    bench = bench_group(subparsers)
    _add_bench_adapt_parser(bench)
