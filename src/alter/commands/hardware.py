"""`alter hardware validate` (the hardware_trials rule) and `alter hardware log` (one trial)."""

import argparse

DEFAULT_LOG = "data/hardware/trials.csv"


def validate(args: argparse.Namespace) -> int:
    from alter import hardware
    from alter.io import write_json_atomic
    from alter.logs import stage
    from alter.provenance import file_sha256, package_versions

    with stage(f"hardware trials from {args.log}"):
        trials = hardware.read_log(args.log)
        result = {
            "source": args.log,
            "source_sha256": file_sha256(args.log),
            "trials": len(trials),
            "transcribed_from_paper": all(t.operator == "paper-transcription" for t in trials),
            "summary": hardware.summarise(trials),
            "packages": package_versions(),
        }
        write_json_atomic(args.out, result)
    print(f"{args.log}: {len(trials)} valid trials -> {args.out}")
    return 0


def log_trial(args: argparse.Namespace) -> int:
    from alter import hardware

    trial = hardware.append_trial(
        args.log,
        method=args.method,
        task=args.task,
        trial=args.trial,
        success=args.success,
        duration_s=args.duration,
        timestamp=args.timestamp,
        operator=args.operator,
        note=args.note,
        video=args.video,
    )
    print(f"{args.log}: logged trial {trial.trial} of {trial.method} on {trial.task} ({args.success})")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    from alter.hardware import METHODS, TASKS

    parser = subparsers.add_parser(
        "hardware",
        help="logged xArm7 trials: validate a log, append a trial",
        description="Check, summarise and extend the log of real xArm7 trials that the hardware table and "
        "figure report.",
    )
    commands = parser.add_subparsers(dest="hardware_command", metavar="ACTION", required=True)

    check = commands.add_parser(
        "validate",
        help="validate a trial log and summarise it as JSON",
        description="Check every row of a hardware trial log and write its success summary per method "
        "and task as JSON (the input of the hardware table and figure).",
    )
    check.add_argument("--log", default=DEFAULT_LOG, help="the trial log (CSV)")
    check.add_argument("--out", required=True, help="the summary JSON to write")
    check.set_defaults(func=validate)

    log = commands.add_parser(
        "log",
        help="append one trial to a log (atomic, safe with several writers)",
        description="Append one real-robot trial to a trial log; the write is atomic, so several "
        "operators can log trials at the same time.",
    )
    log.add_argument("--log", default=DEFAULT_LOG, help="the trial log (CSV), created if absent")
    log.add_argument("--method", required=True, choices=METHODS)
    log.add_argument("--task", required=True, choices=TASKS)
    log.add_argument("--success", required=True, choices=("yes", "no"), help="whether the trial succeeded")
    log.add_argument("--trial", type=int, help="trial index (default: next free index of method and task)")
    log.add_argument("--duration", type=float, help="seconds")
    log.add_argument("--timestamp", help="ISO 8601 (default: now, UTC)")
    log.add_argument("--operator", default="", help="who ran the trial")
    log.add_argument("--note", default="", help="free text")
    log.add_argument("--video", default="", help="path of the trial's video")
    log.set_defaults(func=log_trial)
