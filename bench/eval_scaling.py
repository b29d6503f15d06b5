"""Does an evaluation panel scale with worker processes and with batched episodes?

    .venv/bin/python bench/eval_scaling.py --policy results/default/models/base --task place_return \
        --episodes 8 --repeats 3 --batch-episodes 1 4 --out results/bench/eval_scaling.json

Each run is a fresh `alter.rollout.evaluate_panel` (its episode journal in a new temporary folder, so
nothing is resumed) with one torch thread per worker, as the DAG's eval rules run it. Reports the median
wall time of `--repeats` runs per worker count and the speed-up (target: >= 1.8x from 1 to 2 workers),
plus the panel's successes, which must not depend on the worker count (the episodes are seeded).
With `--batch-episodes 1 K`, every worker count also runs with groups of K episodes in lockstep
(`evaluate_panel(batch_episodes=K)`, one batched policy call per round). Episodes stop at
`--max-steps` (default: the default scale's `sim.max_steps` of the task, as the DAG's panels).

`--jobs 2` runs two copies of each panel at the same time, each in its own process (how Snakemake
runs two one-worker evaluation jobs on two cores); `median_wall_s` is then the wall time of both and
`wall_per_panel_s` half of it, to compare with one panel on two workers. Run it on idle cores.
"""

import argparse
import multiprocessing
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True)
    parser.add_argument("--task", default="place_return")
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--seed", type=int, default=101)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch-episodes", type=int, nargs="+", default=[1])
    parser.add_argument("--max-steps", type=int, default=None, help="episode cap (default: the scale's)")
    parser.add_argument(
        "--jobs", type=int, default=1, help="copies of the panel run at once (one process each)"
    )
    parser.add_argument("--out", default="results/bench/eval_scaling.json")
    args = parser.parse_args()

    from alter.config import load_config
    from alter.errors import AlterError
    from alter.io import write_json_atomic
    from alter.policy import load_policy
    from alter.provenance import package_versions

    max_steps = args.max_steps or load_config("default")["sim"]["max_steps"][args.task]
    sampling = load_policy(args.policy).eval_config.replace(max_steps=max_steps)  # outside the timing
    if args.jobs > 1 and max(args.workers) > 1:
        raise AlterError("--jobs > 1 runs one process per panel: use --workers 1")
    runs: dict[str, dict] = {}
    for batch in args.batch_episodes:
        for workers in args.workers:
            walls, successes = [], set()
            for _ in range(args.repeats):
                panel = (args.policy, args.task, args.episodes, args.seed, workers, batch, sampling)
                start = time.perf_counter()
                if args.jobs > 1:
                    context = multiprocessing.get_context("spawn")
                    with ProcessPoolExecutor(args.jobs, mp_context=context) as pool:
                        reports = list(pool.map(run_panel, [panel] * args.jobs))
                else:
                    reports = [run_panel(panel)]
                walls.append(time.perf_counter() - start)
                successes.update(report["successes"] for report in reports)
            key = f"workers={workers},batch={batch}" + (f",jobs={args.jobs}" if args.jobs > 1 else "")
            median = statistics.median(walls)
            runs[key] = {"workers": workers, "batch_episodes": batch, "jobs": args.jobs, "wall_s": walls,
                         "median_wall_s": median, "wall_per_panel_s": median / args.jobs,
                         "successes": sorted(successes)}  # fmt: skip
            print(f"{key}: median {statistics.median(walls):.1f} s over {args.repeats} runs "
                  f"({', '.join(f'{w:.1f}' for w in walls)}), successes {sorted(successes)}")  # fmt: skip
    first = next(iter(runs))
    speedup = {key: runs[first]["wall_per_panel_s"] / run["wall_per_panel_s"] for key, run in runs.items()}
    for key, value in speedup.items():
        print(f"speed-up of {key} over {first} (per panel): {value:.2f}x")
    write_json_atomic(
        args.out,
        {
            "policy": str(args.policy), "task": args.task, "episodes": args.episodes, "seed": args.seed,
            "max_steps": max_steps,
            "runs": runs, "speedup": speedup, "cpus": os.cpu_count(), "versions": package_versions(),
        },
    )  # fmt: skip
    print(f"wrote {args.out}")


def run_panel(panel: tuple) -> dict:
    """One fresh panel (its journal in a new temporary folder, so nothing is resumed)."""
    from alter.rollout import evaluate_panel

    policy, task, episodes, seed, workers, batch, sampling = panel
    with tempfile.TemporaryDirectory() as scratch:
        return evaluate_panel(
            policy, task, episodes, seed, out=Path(scratch) / "panel.json", workers=workers,
            sampling=sampling, progress=False, batch_episodes=batch,
        )  # fmt: skip


if __name__ == "__main__":
    main()
