"""`alter dvc ...`: DVC's view of the pipeline (dvc.yaml from the DAG), its metrics, and a pull that
leaves Snakemake nothing to do; `alter trace`: the chain behind one number (alter.dvc_pipeline,
alter.report.key_metrics, alter.audit; docs/provenance.md)."""

import argparse
from pathlib import Path


def dvc_yaml(args: argparse.Namespace) -> int:
    from alter.dvc_pipeline import committed_scale, dvc_yaml, probe_workers
    from alter.errors import AlterError
    from alter.io import write_text_atomic

    root = Path(args.root)
    if args.check:
        if not Path(args.check).is_file():
            raise AlterError(
                f"{args.check}: not found; write it: alter dvc yaml --scale {args.scale or 'default'}"
            )
        scale = args.scale or committed_scale(Path(args.check))
        text = dvc_yaml(root, scale, args.workers or probe_workers())
        if Path(args.check).read_text() != text:
            raise AlterError(
                f"{args.check}: differs from the DAG at scale {scale}; regenerate it: "
                f"alter dvc yaml --scale {scale} --out {args.check} (make dvc-yaml)"
            )
        print(f"{args.check}: matches the DAG at scale {scale}")
        return 0
    scale = args.scale or "default"
    text = dvc_yaml(root, scale, args.workers or probe_workers())
    if args.out == "-":
        print(text, end="")
    else:
        write_text_atomic(args.out, text)
        print(f"dvc.yaml of scale {scale}: {len(text.splitlines())} lines -> {args.out}")
    return 0


def metrics(args: argparse.Namespace) -> int:
    from alter.report.key_metrics import key_metrics, write_key_metrics
    from alter.report.results import collect_runs, read_result

    hardware = read_result(Path(args.hardware))
    runs, base = collect_runs(args.results, args.runs) if args.runs else ({}, {})
    ceiling = {Path(path).stem: read_result(Path(path)) for path in args.ceiling}
    rows = key_metrics(hardware, runs, base, ceiling)
    write_key_metrics(rows, Path(args.out), Path(args.summary), args.scale)
    print(f"metrics: {len(rows)} panels -> {args.out}/, {args.summary}")
    return 0


def pull(args: argparse.Namespace) -> int:
    from alter.dvc_pipeline import pull

    pull(Path(args.root), args.scale, args.remote)
    print(f"pulled the results of dvc.lock; Snakemake has nothing to do at scale {args.scale}")
    return 0


def trace(args: argparse.Namespace) -> int:
    from alter.audit import format_links, trace
    from alter.errors import AlterError

    links = trace(args.panel, args.root)
    print(format_links(links))
    wrong = [link for link in links if link.status == "differs" or (link.status == "absent" and link.stage)]
    if wrong:
        raise AlterError(
            f"{wrong[0].path}: {wrong[0].status} ({len(wrong)} of the chain's files); "
            "`dvc status` names what changed since dvc.lock, `make pull` restores the recorded files"
        )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "trace",
        help="the chain behind a panel JSON: policy, checkpoint, base, demos",
        description="Show the chain of files behind an evaluation panel (policy, checkpoint, base, demos) "
        "and check each one against dvc.lock.",
    )
    parser.add_argument("panel", help="a panel JSON under results/SCALE/eval/")
    parser.add_argument("--root", default=".", help="the repository (default: the current folder)")
    parser.set_defaults(func=trace)

    parser = subparsers.add_parser(
        "dvc",
        help="dvc.yaml from the Snakemake DAG, DVC metrics, pull",
        description="Keep DVC's view of the pipeline in step with Snakemake: write dvc.yaml from the DAG, "
        "write the metrics DVC tracks, and pull recorded results.",
    )
    commands = parser.add_subparsers(dest="dvc_command", metavar="ACTION", required=True)

    make = commands.add_parser(
        "yaml",
        help="write dvc.yaml from the DAG of a scale (or check it)",
        description="Write dvc.yaml from the Snakemake DAG of a scale, one stage per rule, or check that "
        "an existing one still matches the DAG.",
    )
    make.add_argument(
        "--scale", help="smoke, default, paper or paper-tiny (default: default; with --check, the file's)"
    )
    make.add_argument("--out", default="dvc.yaml", help="where to write it; - for stdout")
    make.add_argument(
        "--check", metavar="DVC_YAML", help="write nothing: exit 2 unless this file is what the DAG says"
    )
    make.add_argument("--root", default=".", help="the repository (default: the current folder)")
    make.add_argument("--workers", type=int, help="processes that measure which keys each rule reads")
    make.set_defaults(func=dvc_yaml)

    rates = commands.add_parser(
        "metrics",
        help="key success rates, one flat JSON per panel (DVC metrics)",
        description="Write the key success rates of a scale's panels, one flat JSON file per panel that "
        "DVC tracks as metrics, and all of them in one summary JSON.",
    )
    rates.add_argument("--scale", required=True)
    rates.add_argument("--hardware", required=True, help="summary JSON of the hardware_trials rule")
    rates.add_argument("--results", help="the scale's results folder (eval/, models/)")
    rates.add_argument("--runs", nargs="*", default=[], metavar="METHOD/SIZE/BUDGET")
    rates.add_argument("--ceiling", nargs="*", default=[], metavar="PARTNER.json", help="ceiling panels")
    rates.add_argument("--out", required=True, help="the folder of per-panel JSON files")
    rates.add_argument("--summary", required=True, help="all panels in one JSON (the HTML report's)")
    rates.set_defaults(func=metrics)

    fetch = commands.add_parser(
        "pull",
        help="dvc pull, then retime the outputs so Snakemake has nothing to do",
        description="Fetch the results recorded in dvc.lock with dvc pull, then retime the outputs so "
        "that Snakemake finds nothing to rerun.",
    )
    fetch.add_argument("--scale", default="default")
    fetch.add_argument("--remote", help="a DVC remote other than the default")
    fetch.add_argument("--root", default=".", help="the repository (default: the current folder)")
    fetch.set_defaults(func=pull)
