"""`alter <command>`: the only entry point that Snakemake rules call.

Each module in COMMAND_MODULES has `register(subparsers)`, which adds its subcommands and sets
`func` on each parser. Modules import heavy libraries (torch, robosuite) inside their handlers only,
so `alter --help` stays fast. `alter --help` lists the commands in COMMAND_ORDER; every command's
own help page shows its description, its options' defaults and their choices (HelpFormatter).
"""

import argparse
import copy
import ctypes
import importlib
import os
import sys
import traceback

from alter.devices import egl_device_for_process
from alter.errors import AlterError

COMMAND_MODULES = (
    "alter.commands.setup",
    "alter.commands.hardware",
    "alter.commands.report",
    "alter.commands.sim",
    "alter.commands.policy",
    "alter.commands.adapt",
    "alter.commands.diagnostics",
    "alter.commands.provenance",
    "alter.commands.validate",
    "alter.commands.export",
)
# `alter --help` lists the commands in this order (tests/test_cli.py checks it names every command):
# the pipeline's stages in the order data flows through them, then the tools
PIPELINE_STAGES = (
    "demos", "pretrain", "evaluate", "distill", "adapt", "select", "hardware", "tables", "figures", "paper",
)  # fmt: skip
TOOLS = (
    "config",
    "check-render",
    "experts",
    "video",
    "params",
    "bench",
    "trace",
    "dvc",
    "validate",
    "export",
)
COMMAND_ORDER = PIPELINE_STAGES + TOOLS
# the paths a command writes, checked before it starts (alter.io.check_writable): no work is lost to a bad --out
OUTPUT_ARGUMENTS = ("out", "export")


def shown_default(action: argparse.Action) -> str | None:
    """The "(default: ...)" that an option's help ends with: its default as it is typed (a list as its
    items); None where there is none to show (None, "", an empty list, a flag's False)."""
    default = action.default
    if default is None or default is argparse.SUPPRESS or default == "" or action.nargs == 0:
        return None
    if not (action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE)):
        return None  # a required positional argument
    if isinstance(default, list | tuple):
        if not default:
            return None
        default = " ".join(map(str, default))
    return f"(default: {str(default).replace('%', '%%')})"


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """The help pages of `alter`: a description keeps its line breaks (each line wrapped to the
    terminal); every option shows its default (shown_default), unless its help already says it."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        fill = super()._fill_text
        return "\n".join(fill(line, width, indent) for line in text.splitlines())

    def _get_help_string(self, action: argparse.Action) -> str:
        help, default = action.help or "", shown_default(action)
        if default is None or "%(default)" in help or "(default" in help:
            return help
        return f"{help} {default}".lstrip()

    def _format_action(self, action: argparse.Action) -> str:
        if not action.help and shown_default(action):  # argparse writes no help line without a help text
            action = copy.copy(action)
            action.help = shown_default(action)
        return super()._format_action(action)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser with HelpFormatter; its subparsers (add_subparsers' parser_class) are too."""

    def __init__(self, *args, formatter_class: type = HelpFormatter, **kwargs):
        super().__init__(*args, formatter_class=formatter_class, **kwargs)


def put_in_order(subparsers: argparse._SubParsersAction, order: tuple[str, ...]) -> None:
    """List the commands in `order` (in `--help` and in the choices of an error); any command the
    order lacks comes last, in the order it was added."""
    rank = {name: index for index, name in enumerate(order)}
    commands = sorted(subparsers.choices.items(), key=lambda item: rank.get(item[0], len(rank)))
    subparsers.choices.clear()  # the same dict as subparsers._name_parser_map, which parsing reads
    subparsers.choices.update(commands)
    subparsers._choices_actions.sort(key=lambda action: rank.get(action.dest, len(rank)))


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="alter",
        description="Reproduce ALTER, a residual coordination head on a frozen single-arm diffusion policy: "
        "the pipeline's stages and the tools around them.",
        epilog=f"{PIPELINE_STAGES[0]} ... {PIPELINE_STAGES[-1]} are the pipeline's stages, in the order data "
        "flows; the rest are tools.\n"
        "`alter COMMAND --help` describes a command, its options and their defaults.",
    )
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
    put_in_order(subparsers, COMMAND_ORDER)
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

# glibc malloc: blocks up to MMAP_THRESHOLD come from the heap (32 MiB, glibc's largest on 64-bit),
# and a free heap top is handed back to the kernel only beyond TRIM_THRESHOLD
MALLOC_SETTINGS = {"MALLOC_MMAP_THRESHOLD_": 32 * 2**20, "MALLOC_TRIM_THRESHOLD_": 256 * 2**20}
_MALLOPT = {"MALLOC_TRIM_THRESHOLD_": -1, "MALLOC_MMAP_THRESHOLD_": -3}  # M_TRIM_THRESHOLD, M_MMAP_THRESHOLD


def keep_freed_memory(environ=None) -> str | None:
    """Let glibc keep the memory of freed tensors for the next ones, in this process (mallopt) and in
    the processes it starts (MALLOC_*_ environment variables, read by glibc at start-up); returns what
    was set, if anything.

    With glibc's defaults the sampler's denoiser calls hand their large intermediate buffers back to
    the kernel and take fresh pages for the next: 3,700-7,500 page faults per 16 batched action chunks
    of the default base (one thread), 2,600 per default training step. With these settings: 0-16 per
    16 chunks and 1,550 per step (docs/policy.md, "Freed memory"). The numbers computed are the same.
    The caller's own MALLOC_* or GLIBC_TUNABLES settings win; off glibc (no mallopt) nothing is set.
    """
    environ = os.environ if environ is None else environ
    if any(name.startswith("MALLOC_") for name in environ) or "malloc" in environ.get("GLIBC_TUNABLES", ""):
        return None
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return None
    for name, value in MALLOC_SETTINGS.items():
        if not mallopt(_MALLOPT[name], value):
            return None
    environ.update({name: str(value) for name, value in MALLOC_SETTINGS.items()})
    return " ".join(f"{name}={value}" for name, value in MALLOC_SETTINGS.items())


def main(argv: list[str] | None = None) -> int:
    # Headless rendering: EGL on Mesa's llvmpipe unless the caller chose (osmesa also works); on the
    # GPU a job was given (CUDA_VISIBLE_DEVICES), when it was given one (alter.devices).
    os.environ.setdefault("MUJOCO_GL", "egl")
    egl_device_for_process()
    parser = build_parser()
    args = parser.parse_args(argv)
    set_omp_wait_policy(getattr(args, "threads", None))
    keep_freed_memory()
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
