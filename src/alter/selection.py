"""Checkpoint selection: every EMA checkpoint of an adaptation run on one selection panel
(alter.panels.evaluate_panel), the best kept (what `alter select` runs)."""

import os
import time
from pathlib import Path
from typing import Any

from alter.models.config import EvalConfig
from alter.panels import evaluate_panel
from alter.rollout import EnvFactory, PolicyLoader
from alter.study import COLLAB_TASK, ROBOT


def select_checkpoint(
    run_dir: str | os.PathLike,
    episodes: int,
    panel_seed: int,
    out: str | os.PathLike | None = None,
    task: str = COLLAB_TASK,
    workers: int = 1,
    sampling: EvalConfig | None = None,
    robot: str = ROBOT,
    make_env: EnvFactory | None = None,
    load_policy: PolicyLoader | None = None,
    progress: bool = True,
    batch_episodes: int = 1,
) -> dict[str, Any]:
    """Evaluate every EMA checkpoint RUN/checkpoints/ema_*.safetensors on one panel of `task` and
    choose the highest success rate (ties: the later step). Returns (and writes, if `out`) the JSON."""
    from alter.errors import AlterError
    from alter.io import write_json_atomic
    from alter.provenance import package_versions

    start = time.perf_counter()
    checkpoints = sorted(Path(run_dir, "checkpoints").glob("ema_*.safetensors"))
    if not checkpoints:
        raise AlterError(
            f"{run_dir}: no checkpoints/ema_*.safetensors; run `alter adapt --out {run_dir}` first"
        )
    results = []
    for path in checkpoints:
        step = int(path.stem.split("_")[-1])
        report = evaluate_panel(
            path, task, episodes, panel_seed, workers=workers, sampling=sampling, robot=robot,
            make_env=make_env, load_policy=load_policy, progress=progress, batch_episodes=batch_episodes,
        )  # fmt: skip
        results.append(
            {"step": step, "path": str(path), "sha256": report["policy_sha256"], "successes": report["successes"],
             "success_rate": report["success_rate"], "subgoals": report["subgoals"],
             "per_episode": [{k: e[k] for k in ("index", "seed", "mode", "success", "length")}
                             for e in report["per_episode"]]}
        )  # fmt: skip
    chosen = max(results, key=lambda r: (r["success_rate"], r["step"]))
    selection = {
        "run": str(run_dir),
        "task": task,
        "episodes": episodes,
        "panel_seed": panel_seed,
        "batch_episodes": batch_episodes,
        "eval": report["eval"],
        "checkpoints": results,
        "chosen": {k: chosen[k] for k in ("step", "path", "sha256", "successes", "success_rate")},
        "rule": "highest success rate on the selection panel; ties go to the later step",
        "versions": package_versions(),
        "wall_time_s": time.perf_counter() - start,
    }
    if out is not None:
        write_json_atomic(out, selection)
    return selection
