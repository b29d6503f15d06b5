"""`alter validate FILE...`: check any file the pipeline writes or reads, on request.

By kind, told by the suffix (a JSON file's kind by its fields): an episode file (.hdf5: demos or
replay, every dataset read against its checksum), a checkpoint (.safetensors, or a folder holding
model.safetensors), a resume state (train_state.pt), a results JSON (checksum, and the fields the
report reads), a scale config (.yaml, validated against the schemas) or a hardware trial log (.csv).
One line per file on stdout when it is sound; the first problem is one error line (exit code 2).
"""

import argparse
from pathlib import Path


def describe(path: Path) -> str:
    """What `path` is and that it is sound (one line), or AlterError naming what is wrong."""
    from alter.errors import AlterError

    if path.is_dir():
        if (path / "model.safetensors").is_file():
            return describe_checkpoint(path / "model.safetensors")
        raise AlterError(f"{path}: a folder without model.safetensors; name a file (or a policy folder)")
    if not path.exists():
        raise AlterError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix in (".hdf5", ".h5"):
        return describe_episodes(path)
    if suffix == ".safetensors":
        return describe_checkpoint(path)
    if suffix == ".pt":
        return describe_state(path)
    if suffix == ".json":
        return describe_json(path)
    if suffix in (".yaml", ".yml"):
        from alter.config import load_config

        config = load_config(str(path))
        return f"scale config '{config['scale']}': valid against workflow/schemas (defaults filled)"
    if suffix == ".csv":
        from alter.hardware import read_log

        trials = read_log(path)
        return f"hardware trial log: {len(trials)} valid trials"
    raise AlterError(
        f"{path}: not a kind alter validate knows; give an .hdf5, .safetensors, .pt, .json, .yaml or .csv file"
    )


def describe_episodes(path: Path) -> str:
    from alter.data import store

    meta = store.validate(path, deep=True)
    samples = sum(attrs["length"] for _, attrs in store.demo_attributes(path))
    return (
        f"episode file ({meta['task']}, {meta.get('n_demos', '?')} demos, {samples} samples, "
        f"{meta['n_agents']} agent(s)): every dataset matches its checksum"
    )


def describe_checkpoint(path: Path) -> str:
    from alter.checkpoints import load_weights

    tensors, config = load_weights(path)
    step = f", step {config['step']}" if "step" in config else ""
    return f"checkpoint ({config.get('format', 'unknown format')}{step}, {len(tensors)} tensors): checksum matches"


def describe_state(path: Path) -> str:
    from alter.errors import AlterError
    from alter.train import DamagedRun, read_state

    try:
        state = read_state(path)
    except DamagedRun as error:
        raise AlterError(f"{error}; delete its run folder or rerun with --restart-changed") from None
    return f"resume state at step {state['step']}: checksum matches"


def describe_json(path: Path) -> str:
    from alter.io import read_json
    from alter.report.results import check_result, result_kind

    data = read_json(path)
    kind = result_kind(data)
    if kind is None:
        return "JSON file: checksum matches"
    check_result(path, data, kind)
    return f"results JSON ({kind}): checksum matches and the fields the report reads are sound"


def validate(args: argparse.Namespace) -> int:
    for name in args.files:
        print(f"{name}: ok, {describe(Path(name))}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "validate",
        help="check files the pipeline writes or reads: checksums, format, fields",
        description="Check files the pipeline writes or reads (episode files, checkpoints, resume states, "
        "results JSON, scale configs, trial logs): their checksums, format and the fields readers need; "
        "one line per sound file, exit code 2 at the first problem.",
    )
    parser.add_argument("files", nargs="+", metavar="FILE", help=".hdf5, .safetensors (or a policy folder), "
                        "train_state.pt, .json, .yaml or .csv")  # fmt: skip
    parser.set_defaults(func=validate)
