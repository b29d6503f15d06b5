"""Subcommands of the `alter` CLI, one module per area (see alter.cli.COMMAND_MODULES).

Every parser a module adds needs a `description` (its help page's first sentence, for users) and
`help` (its line in the parent's list); tests/test_cli.py walks every help page.
"""

import argparse

# The names the options offer as choices and their defaults: alter.study, which imports neither
# robosuite nor torch, so `alter --help` stays fast.
from alter.study import COLLAB_TASK, METHOD_NAMES, PRIMARY_SIZE, ROBOT, ROBOTS, SIZES, SOURCE_TASKS, TASKS

__all__ = ["COLLAB_TASK", "METHOD_NAMES", "PRIMARY_SIZE", "ROBOT", "ROBOTS", "SIZES", "SOURCE_TASKS", "TASKS"]


def add_protocol_scale(parser: argparse.ArgumentParser, what: str) -> None:
    """`--scale` of the commands that run a step of the protocol (evaluate, select, distill, demos):
    the step's settings come from the scale's config, and any option given beside it wins."""
    parser.add_argument(
        "--scale",
        metavar="NAME|FILE.yaml",
        help=f"take {what} from this scale's config (smoke, default, paper, paper-tiny or a scale YAML "
        "file), as the workflow's rules do; options given beside it win",
    )


def fill_from_scale(args: argparse.Namespace, options, fallbacks: dict, required: tuple = ()) -> None:
    """Every option of `args` left unset (None) takes its value from the scale's settings,
    `options(config)` on the config --scale names (alter.config.*_options; not called without
    --scale), else from `fallbacks`; an option in `required` still unset is an error."""
    from alter.errors import AlterError

    scale = {}
    if args.scale is not None:
        from alter.config import load_config

        scale = options(load_config(args.scale))
    for source in (scale, fallbacks):
        for key, value in source.items():
            if getattr(args, key, None) is None:
                setattr(args, key, value)
    missing = [f"--{key.replace('_', '-')}" for key in required if getattr(args, key, None) is None]
    if missing:
        raise AlterError(f"{' '.join(missing)}: required (or give --scale to take it from a scale's config)")


def bench_group(subparsers: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """The sub-commands of `alter bench`, shared by every module that adds a benchmark."""
    bench = subparsers.choices.get("bench")
    if bench is None:
        bench = subparsers.add_parser(
            "bench",
            help="measure speeds on this machine (JSON under results/bench)",
            description="Measure speeds and diagnostics of the simulator, the policies and the adaptation "
            "methods on this machine; each writes a JSON file under results/bench.",
        )
        return bench.add_subparsers(dest="bench_command", metavar="WHAT", required=True)
    for action in bench._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    raise RuntimeError("the bench command has no sub-commands")


def add_restart_flag(parser: argparse.ArgumentParser) -> None:
    """`--restart-changed` of the training commands (alter.train.train(restart_changed=...))."""
    parser.add_argument(
        "--restart-changed",
        action="store_true",
        help="if --out holds a run of another config, seed or data, or a damaged resume state, delete it "
        "and start over (the workflow's rules pass this; without it such a folder is refused)",
    )


def add_scale_arguments(parser: argparse.ArgumentParser) -> None:
    """`--scale NAME|FILE.yaml` and `--override KEY=VALUE ...` of the training commands
    (alter.config.load_config: the result is validated against the schemas)."""
    parser.add_argument(
        "--scale", default="default", help="smoke, default, paper or paper-tiny, or a scale YAML file"
    )
    parser.add_argument(
        "--override",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="dotted changes of the scale's config, e.g. train.lr=0.003 adapt.collab_batch=32 "
        "(recorded in the run's checkpoint config)",
    )


def add_device_argument(parser: argparse.ArgumentParser, default: str, what: str) -> None:
    """`--device auto|cpu|cuda` (alter.devices.resolve_device: auto = cuda where torch sees a GPU)."""
    from alter.devices import DEVICES, device_choice

    parser.add_argument(
        "--device",
        type=device_choice,
        default=default,
        metavar="|".join(DEVICES),
        help=f"where {what} computes: auto = cuda when torch sees a GPU, else cpu; cuda (or cuda:N) "
        "where there is none is an error (default: %(default)s)",
    )
