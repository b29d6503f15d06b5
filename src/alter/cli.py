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
    "alter.commands.provenance",
    "alter.commands.validate",
)
# the paths a command writes, checked before it starts (alter.io.check_writable): no work is lost to a bad --out
OUTPUT_ARGUMENTS = ("out", "export")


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


def set_omp_wait_policy(threads: int | None, cores: int | None = None) -> str | None:
    """Choose how idle OpenMP threads wait, before torch is imported; returns what was set, if anything.

    Measured on 2 cores with the default-scale training loop (docs/policy.md, "OpenMP threads"): with
    the cores to itself, OpenMP's default spin gives 1,550 samples/s and passive waiting 1,180; with one
    other busy process, spinning collapses to 64-530 and passive gives 760. A job whose threads fill
    its cores (Snakemake's `{threads}` = `--cores`, a SLURM allocation) therefore spins briefly
    (GOMP_SPINCOUNT 10,000: 1,430 idle, 550 beside a busy process); a job with fewer threads than
    cores shares them with sibling jobs and waits passively. The caller's own OMP_WAIT_POLICY or
    GOMP_SPINCOUNT always wins.
    """
    if "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        return None
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    if threads is not None and threads < cores:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        return "OMP_WAIT_POLICY=PASSIVE"
    os.environ["GOMP_SPINCOUNT"] = str(SPIN_COUNT)
    return f"GOMP_SPINCOUNT={SPIN_COUNT}"


SPIN_COUNT = 10_000  # OpenMP busy-wait iterations before a thread sleeps (libgomp's default: 300,000)


def main(argv: list[str] | None = None) -> int:
    # Headless rendering: EGL on Mesa's llvmpipe unless the caller chose (osmesa also works).
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    set_omp_wait_policy(getattr(args, "threads", None))
    try:
        outputs = [getattr(args, name) for name in OUTPUT_ARGUMENTS if getattr(args, name, None)]
        if outputs:
            from alter.io import check_writable

            for path in outputs:
                check_writable(path)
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
