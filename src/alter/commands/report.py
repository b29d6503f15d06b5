"""`alter tables` and `alter figures`: the paper's tables and figures from the results JSON files."""

import argparse
from pathlib import Path


def _load_json(path: str) -> dict:
    from alter.report.results import read_result

    return read_result(Path(path))


def tables(args: argparse.Namespace) -> int:
    from alter.errors import AlterError
    from alter.io import write_text_atomic
    from alter.logs import stage
    from alter.report import tables as t
    from alter.report.reference import load_reference
    from alter.report.results import collect_runs
    from alter.report.tables import hardware_table

    reference = load_reference(args.reference)
    out = Path(args.out)
    with stage(f"tables -> {out}"):
        made = [hardware_table(_load_json(args.hardware), reference)]
        if args.runs:
            runs, base = collect_runs(args.results, args.runs)
            made += [
                t.coordination_table(runs, args.primary_size, reference),
                t.subgoal_table(runs, args.primary_size),
                t.retention_table(runs, base, args.primary_size, reference),
                t.head_size_table(runs, args.ablation_budget, reference),
            ]
        if args.ceiling:
            ceiling = {Path(path).stem: _load_json(path) for path in args.ceiling}
            unknown = sorted(set(ceiling) - {name for name, _, _ in t.CEILING_PANELS})
            if unknown:
                raise AlterError(
                    f"--ceiling {', '.join(unknown)}: name the panels "
                    + ", ".join(f"{name}.json" for name, _, _ in t.CEILING_PANELS)
                )
            made.append(t.ceiling_table(ceiling))
        for table in made:
            write_text_atomic(out / f"{table.name}.tex", table.to_tex(args.scale))
            write_text_atomic(out / f"{table.name}.csv", table.to_csv(args.scale))
    print(f"tables: {', '.join(t.name for t in made)} -> {out}")
    return 0


def figures(args: argparse.Namespace) -> int:
    from alter.logs import stage
    from alter.report import figures as f
    from alter.report.figures import hardware_figure
    from alter.report.reference import load_reference
    from alter.report.results import collect_runs

    reference = load_reference(args.reference)
    out = Path(args.out)
    with stage(f"figures -> {out}"):
        hardware_figure(_load_json(args.hardware), reference, out / "hardware", args.scale)
        made = ["hardware"]
        if args.runs:
            runs, base = collect_runs(args.results, args.runs)
            f.coordination_figure(runs, args.primary_size, reference, out / "coordination", args.scale)
            f.retention_figure(runs, base, args.primary_size, out / "retention", args.scale, reference)
            f.head_size_figure(runs, args.ablation_budget, out / "head_size", args.scale, reference)
            f.learning_curves_figure(runs, args.primary_size, out / "learning_curves", args.scale)
            made += ["coordination", "retention", "head_size", "learning_curves"]
    print(f"figures: {', '.join(made)} -> {out}")
    return 0


def paper(args: argparse.Namespace) -> int:
    from alter.logs import stage
    from alter.report.paper import build_report

    with stage(f"report {args.source} -> {args.out}"):
        build_report(Path(args.source), Path(args.results), args.scale, Path(args.out))
    print(f"report: {args.out}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    from alter.commands import PRIMARY_SIZE, SIZES

    for name, func, what, description in (
        ("tables", tables, "booktabs .tex + .csv",
         "Write the paper's tables, each as a booktabs .tex and a .csv file, from a scale's results JSON files."),
        ("figures", figures, "PDF + PNG",
         "Draw the paper's figures, each as a PDF and a PNG, from a scale's results JSON files."),
    ):  # fmt: skip
        parser = subparsers.add_parser(
            name, help=f"the paper's {name} ({what}) from results JSON files", description=description
        )
        parser.add_argument(
            "--scale", required=True, help="the scale that produced the results (shown in headers)"
        )
        parser.add_argument("--hardware", required=True, help="summary JSON of the hardware_trials rule")
        parser.add_argument("--reference", default="data/reference/paper.csv", help="the paper's numbers")
        parser.add_argument("--results", help="the scale's results folder (eval/, models/)")
        parser.add_argument("--runs", nargs="*", default=[], metavar="METHOD/SIZE/BUDGET",
                            help="adaptation runs to tabulate (the pipeline's list)")  # fmt: skip
        parser.add_argument(
            "--primary-size", default=PRIMARY_SIZE, choices=SIZES, help="head size of the main study"
        )
        parser.add_argument("--ablation-budget", type=int, default=20, help="budget of the head-size study")
        parser.add_argument("--out", required=True, help="output folder")
        if name == "tables":
            parser.add_argument("--ceiling", nargs="*", default=[], metavar="NAME.json",
                                help="ceiling-diagnostic panels (base, expert0, expert1, experts, *_hidden .json)")  # fmt: skip
        parser.set_defaults(func=func)

    parser = subparsers.add_parser(
        "paper",
        help="build the LaTeX reproduction report with latexmk",
        description="Build the reproduction report, a PDF, from its LaTeX source and a scale's tables and "
        "figures, with latexmk.",
    )
    parser.add_argument(
        "--scale", required=True, help="the scale that produced the results (named in the report)"
    )
    parser.add_argument("--source", default="paper/alter-reproduction.tex", help="the report's LaTeX source")
    parser.add_argument("--results", required=True, help="the scale's results folder (tables/, figures/)")
    parser.add_argument("--out", required=True, help="the PDF to write")
    parser.set_defaults(func=paper)
