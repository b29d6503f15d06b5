"""Does an evaluation panel scale with worker processes and with batched episodes?

    .venv/bin/python bench/eval_scaling.py --policy results/default/models/base --task place_return \
        --episodes 8 --repeats 3 --batch-episodes 1 4 --out results/bench/eval_scaling.json

Each run is a fresh `alter.rollout.evaluate_panel` (its episode journal in a new temporary folder, so
nothing is resumed) with one torch thread per worker, as the DAG's eval rules run it. Reports the median
wall time of `--repeats` runs per worker count and the speed-up (target: >= 1.8x from 1 to 2 workers),
plus the panel's successes, which must not depend on the worker count (the episodes are seeded).
With `--batch-episodes 1 K`, every worker count also runs with groups of K episodes in lockstep
(`evaluate_panel(batch_episodes=K)`, one batched policy call per round). Run it on idle cores.
"""

import argparse
import os
import statistics
import tempfile
import time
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
    parser.add_argument("--out", default="results/bench/eval_scaling.json")
    args = parser.parse_args()

    from alter.io import write_json_atomic
    from alter.provenance import package_versions
    from alter.rollout import evaluate_panel

    runs: dict[str, dict] = {}
    for batch in args.batch_episodes:
        for workers in args.workers:
            walls, successes = [], set()
            for _ in range(args.repeats):
                with tempfile.TemporaryDirectory() as scratch:
                    start = time.perf_counter()
                    report = evaluate_panel(
                        args.policy, args.task, args.episodes, args.seed,
                        out=Path(scratch) / "panel.json", workers=workers, progress=False, batch_episodes=batch,
                    )  # fmt: skip
                    walls.append(time.perf_counter() - start)
                successes.add(report["successes"])
            key = f"workers={workers},batch={batch}"
            runs[key] = {"workers": workers, "batch_episodes": batch, "wall_s": walls,
                         "median_wall_s": statistics.median(walls), "successes": sorted(successes)}  # fmt: skip
            print(f"{key}: median {statistics.median(walls):.1f} s over {args.repeats} runs "
                  f"({', '.join(f'{w:.1f}' for w in walls)}), successes {sorted(successes)}")  # fmt: skip
    base = runs[f"workers={args.workers[0]},batch={args.batch_episodes[0]}"]["median_wall_s"]
    speedup = {key: base / run["median_wall_s"] for key, run in runs.items()}
    for key, value in speedup.items():
        print(
            f"speed-up of {key} over workers={args.workers[0]},batch={args.batch_episodes[0]}: {value:.2f}x"
        )
    write_json_atomic(
        args.out,
        {
            "policy": str(args.policy), "task": args.task, "episodes": args.episodes, "seed": args.seed,
            "runs": runs, "speedup": speedup, "cpus": os.cpu_count(), "versions": package_versions(),
        },
    )  # fmt: skip
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
