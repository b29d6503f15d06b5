"""`alter export robomimic`: an episode file in the layout other tools read."""

import argparse


def export_robomimic(args: argparse.Namespace) -> int:
    from alter.data.robomimic import export_robomimic as export

    summary = export(args.file, args.out, args.agent)
    who = "all agents" if args.agent is None else f"agent {args.agent}"
    print(
        f"robomimic file ({who}: {', '.join(summary['obs_keys'])}; {summary['demos']} demos, "
        f"{summary['samples']} samples, next_obs included) -> {args.out}"
    )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export",
        help="an episode file in another tool's layout (robomimic)",
        description="Write an episode file (demos or replay) in the layout another tool reads.",
    )
    formats = parser.add_subparsers(dest="format", metavar="FORMAT", required=True)
    robomimic = formats.add_parser(
        "robomimic",
        help="robomimic 0.3.0's layout: next_obs, env_args with its type",
        description="Write an episode file as robomimic 0.3.0's SequenceDataset reads it with its defaults "
        "(next_obs per observation key, env_args with robomimic's env type); with --agent, one robot's "
        "observation keys and its 7 action columns (docs/data-format.md, 'Reading with robomimic').",
    )
    robomimic.add_argument("file", metavar="FILE", help="an episode file (.hdf5) that alter wrote")
    robomimic.add_argument("--out", required=True, help="the robomimic .hdf5 to write")
    robomimic.add_argument(
        "--agent", type=int, help="keep only this agent's keys and action columns (default: all agents)"
    )
    robomimic.set_defaults(func=export_robomimic)
