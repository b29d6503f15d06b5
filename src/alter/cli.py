"""`alter <command>`: the only entry point that Snakemake rules call.

Each module in COMMAND_MODULES has `register(subparsers)`, which adds its subcommands and sets
`func` on each parser. Modules import heavy libraries (torch, robosuite) inside their handlers only,
so `alter --help` stays fast.
"""

import argparse
import importlib
import os
import sys
import traceback

from alter.errors import AlterError

COMMAND_MODULES = (
    "alter.commands.setup",
    "alter.commands.hardware",
    "alter.commands.report",
    "alter.commands.sim",
    "alter.commands.policy",
    "alter.commands.adapt",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="alter", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show Python tracebacks on errors")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as missing:
            if missing.name != name:
                raise
            continue
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Headless rendering: EGL on Mesa's llvmpipe unless the caller chose (osmesa also works).
    os.environ.setdefault("MUJOCO_GL", "egl")
    # OpenMP threads that spin while waiting make torch ~4x slower whenever another job shares the
    # cores (measured: 92-109 ms vs 24-47 ms per training step); passive waiting costs nothing idle.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except AlterError as error:
        if args.debug:
            traceback.print_exc()
        print(f"alter {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"alter {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
