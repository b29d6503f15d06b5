"""What the study costs to compute, behind `alter bench gpu-estimate` and `alter bench eval-scaling`.

    gpu_estimate(scale, tflops)      a scale's training GPU-hours: counted FLOPs, an assumed throughput
    eval_scaling(policy, task, ...)  a panel's wall time against workers, batched episodes and jobs
    panel_profile(policy, task, ...) where a panel's wall time goes: the policy's act, the env's step

Each returns the report its command writes (without the package versions, which the command adds).
"""

import contextlib
import multiprocessing
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from alter.errors import AlterError
from alter.study import PLACE_RETURN, PRIMARY_SIZE, SOURCE_TASKS, scale_runs

# --- GPU-hours from counted FLOPs ---------------------------------------------------------------

BASE_RUN = "base"  # the pretraining of the base policy, beside the adaptation runs


def count_flops(fn) -> int:
    """Floating-point operations of fn() (torch.utils.flop_counter: matmuls and convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def _random_batch(model, rows: int, source: list[int] | None = None) -> dict:
    """A training batch of the model's observation shapes (FLOPs do not depend on the values)."""
    import torch

    out = {"actions": torch.rand(rows, model.horizon, model.action_dim) * 2 - 1}
    if "rgb" in model.obs_keys:
        out["rgb"] = torch.randint(0, 256, (rows, model.image_size, model.image_size, 3), dtype=torch.uint8)
    if "state" in model.obs_keys:
        out["state"] = torch.randn(rows, model.state_dim)
    if "proprio" in model.obs_keys:
        out["proprio"] = torch.randn(rows, model.proprio_dim)
    if source is not None:
        out["source"] = torch.tensor(source)
    return out


def _method_policy(method, model, size: str, sampling):
    """The network a method trains, as its runs build it: the base (fine-tunes), the base with a head of
    `size` (ALTER), or a fresh DiT matched to base + head (FS); random weights (FLOPs only)."""
    from alter.models.sizing import base_parameters, head_config, head_parameters, match_from_scratch
    from alter.policy import AdaptedPolicy, DiffusionPolicy

    if method.start == "base+head":
        policy = AdaptedPolicy(model, head_config(model, size), sampling)
        if method.tunes_base_encoding:  # ALTER-enc: the backward pass reaches the base's encoding too
            policy.tune_base_encoder()
            policy.hold_base_on_replay()
        return policy
    if method.start == "fresh":
        target = base_parameters(model) + head_parameters(model, head_config(model, size))
        return DiffusionPolicy(match_from_scratch(model, target).model, sampling)
    return DiffusionPolicy(model, sampling)


def train_flops_per_sample(policy, loss_fn, model, rows: int, mixed: bool) -> float:
    """FLOPs of one training step (forward + backward) per sample; `mixed`: half the rows replay."""
    import torch

    from alter.methods import COLLAB, REPLAY

    source = [COLLAB] * (rows // 2) + [REPLAY] * (rows - rows // 2) if mixed else None
    data, generator = _random_batch(model, rows, source), torch.Generator().manual_seed(0)
    return count_flops(lambda: loss_fn(policy, data, generator).backward()) / rows


def gpu_estimate(
    scale: str = "paper", tflops: float = 100.0, batch: int = 2, rates: dict[str, Any] | None = None
) -> dict[str, Any]:
    """GPU-hours of a scale's training at an assumed sustained `tflops` TFLOP/s: FLOPs per sample of one
    step of each method's network (`batch` samples counted) x steps x batch x runs, the runs those of
    alter.study.scale_runs(adapt); ALTER and FS are counted at the main head size (adapt.size) for
    every run, an overestimate for the smaller heads. Also the FLOPs of one action chunk at inference
    and the episodes the evaluations run (on CPUs, not in the GPU figure).

    With `rates` (alter.gpu_check.measured_rates: samples/s measured by `alter bench gpu-check`) the
    hours are steps x batch / the measured samples/s instead: the base's rate for the base and the
    fine-tunes (FT-*: the base's network), ALTER-L's for ALTER, FS-L's for FS; `throughput` says which
    was used, and `achieved_tflops` what the measured rates come to in counted FLOPs."""
    import torch

    from alter.config import load_config
    from alter.methods import adapt_config, get_method, method_loss
    from alter.models.config import get_scale
    from alter.policy import DiffusionPolicy
    from alter.pretrain import base_denoising_loss, scale_model

    if batch < 2:
        raise AlterError(f"batch = {batch}: count at least 2 samples (one two-arm row, one replay row)")
    config, settings, model = load_config(scale), get_scale(scale), scale_model(scale)
    adapt, panels, training = config["adapt"], config["panels"], adapt_config(scale)
    size, runs_of = adapt["size"], [run.split("/")[0] for run in scale_runs(adapt)]
    base = DiffusionPolicy(model, settings.eval)
    per_sample = {
        BASE_RUN: train_flops_per_sample(base, base_denoising_loss(settings.train), model, batch, False)
    }
    runs = {BASE_RUN: {"jobs": 1, "steps": settings.train.steps, "batch": settings.train.batch_size}}
    flops_key = {BASE_RUN: BASE_RUN}
    for name in adapt["methods"]:
        method = get_method(name)
        run = training.train_config(settings.train, method)
        runs[name] = {"jobs": runs_of.count(name), "steps": run.steps, "batch": run.batch_size}
        flops_key[name] = f"{name}_{size}" if method.has_head_size else BASE_RUN
        if flops_key[name] not in per_sample:
            policy = _method_policy(method, model, size, settings.eval)
            loss = method_loss(method, settings.train, training.retention_weight)
            per_sample[flops_key[name]] = train_flops_per_sample(
                policy, loss, model, batch, method.uses_replay
            )
    base.eval()
    observation = {
        key: value[0].numpy() for key, value in _random_batch(model, 1).items() if key != "actions"
    }
    with torch.no_grad():
        chunk = count_flops(lambda: base.act([observation]))
    if rates is None:
        hours = {
            name: run["jobs"]
            * run["steps"]
            * run["batch"]
            * per_sample[flops_key[name]]
            / (tflops * 1e12)
            / 3600
            for name, run in runs.items()
        }
        throughput: dict[str, Any] = {"source": "assumed", "tflops": tflops}
    else:
        if size != PRIMARY_SIZE:
            raise AlterError(
                f"adapt.size = {size}: gpu-check measures head {PRIMARY_SIZE} only; use --tflops"
            )
        measured = rates["samples_per_s"]
        # gpu-check times the base, ALTER-L and FS-L: a run trains at the rate of the model it starts
        # from (ALTER-enc at ALTER-L's, although its extra backward through the encoding is not timed)
        rate_of = {"base+head": "ALTER_L", "fresh": "FS_L", "base": "base"}
        hours = {
            name: run["jobs"] * run["steps"] * run["batch"]
            / measured[rate_of[get_method(name).start] if name != BASE_RUN else "base"] / 3600
            for name, run in runs.items()
        }  # fmt: skip
        achieved = {key: measured[key] * per_sample[flops] / 1e12
                    for key, flops in (("base", BASE_RUN), ("ALTER_L", f"ALTER_{size}"), ("FS_L", f"FS_{size}"))
                    if flops in per_sample}  # fmt: skip
        throughput = {"source": "measured", **rates, "achieved_tflops": achieved}
    hours["total"] = sum(hours.values())
    adaptations = len(runs_of)
    checkpoints = adapt["steps"] // adapt["checkpoint_every"]
    return {
        "scale": scale,
        "assumed_tflops": tflops if rates is None else None,
        "throughput": throughput,
        "head_size": size,
        "train_flops_per_sample": per_sample,
        "inference_flops_per_chunk": chunk,
        "runs": {name: run | {"flops_per_sample": flops_key[name]} for name, run in runs.items()},
        "training_gpu_hours": hours,
        "episodes": {
            "selection": adaptations * checkpoints * panels["selection_episodes"],
            "coordination": adaptations * panels["coordination_episodes"],
            "source": (adaptations + 1) * len(SOURCE_TASKS) * panels["source_episodes"],
        },
    }


# --- evaluation panels against workers ----------------------------------------------------------


def paired_ratio(numerators, denominators) -> float:
    """The median of the ratios of paired measurements (numerators[r] / denominators[r], one pair
    per round): on a machine whose speed drifts between rounds, each ratio compares neighbours."""
    return statistics.median(a / b for a, b in zip(numerators, denominators, strict=True))


def run_panel(panel: tuple) -> dict:
    """One fresh panel (its journal in a new temporary folder, so nothing is resumed)."""
    from alter.panels import evaluate_panel

    policy, task, episodes, seed, workers, batch, sampling = panel
    with tempfile.TemporaryDirectory() as scratch:
        return evaluate_panel(
            policy, task, episodes, seed, out=Path(scratch) / "panel.json", workers=workers,
            sampling=sampling, progress=False, batch_episodes=batch,
        )  # fmt: skip


def _timed(panel: tuple, jobs: int, fresh: bool = False) -> tuple[float, list[dict]]:
    """Wall time of `jobs` copies of a panel run at once: one fresh process each when jobs > 1 or
    `fresh` (each pays its start-up, as a DAG job does), else in this process."""
    start = time.perf_counter()
    if jobs > 1 or fresh:
        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            reports = list(pool.map(run_panel, [panel] * jobs))
    else:
        reports = [run_panel(panel)]
    return time.perf_counter() - start, reports


def eval_scaling(
    policy: str | os.PathLike,
    task: str = PLACE_RETURN,
    episodes: int = 8,
    seed: int = 101,
    workers=(1, 2),
    repeats: int = 3,
    batch_episodes=(1,),
    max_steps: int | None = None,
    jobs=(1,),
    scale: str = "default",
    log=print,
) -> dict[str, Any]:
    """Wall times of `repeats` fresh panels per setting (batch_episodes x workers x jobs), with one
    torch thread per worker as the DAG's eval rules run them. A setting with jobs > 1 runs that many
    one-process copies at once (wall_per_panel_s: the wall time / jobs). The settings take turns
    within each of `repeats` rounds, and a setting's speed-up over the first is the median of its
    rounds' own ratios: a machine whose speed drifts between rounds (up to 1.5x within a minute here)
    then still compares neighbours. When `jobs` compares copies, the one-copy setting runs in a fresh
    process too, so that every setting pays a process's start-up (imports, the policy, the first
    env's compile), as the DAG's evaluation jobs do. Episodes stop at `max_steps` (default: the
    scale's sim.max_steps of the task, as the DAG's panels)."""
    from alter.checkpoints import load_policy
    from alter.config import load_config

    jobs = (jobs,) if isinstance(jobs, int) else tuple(jobs)
    if max(jobs) > 1 and max(workers) > 1:
        raise AlterError("--jobs > 1 runs one process per panel: use --workers 1")
    max_steps = max_steps or load_config(scale)["sim"]["max_steps"][task]
    sampling = load_policy(policy).eval_config.replace(max_steps=max_steps)  # outside the timing
    settings = {
        f"workers={count},batch={batch}" + (f",jobs={copies}" if copies > 1 else ""): (count, batch, copies)
        for batch in batch_episodes
        for count in workers
        for copies in jobs
    }
    timed: dict[str, list[tuple[float, list[dict]]]] = {key: [] for key in settings}
    for round_ in range(repeats):
        for key, (count, batch, copies) in settings.items():
            panel = (str(policy), task, episodes, seed, count, batch, sampling)
            timed[key].append(_timed(panel, copies, fresh=max(jobs) > 1))
            log(f"round {round_ + 1}/{repeats}, {key}: {timed[key][-1][0]:.1f} s")
    runs: dict[str, dict] = {}
    for key, (count, batch, copies) in settings.items():
        walls = [wall for wall, _ in timed[key]]
        successes = sorted({report["successes"] for _, reports in timed[key] for report in reports})
        median = statistics.median(walls)
        runs[key] = {"workers": count, "batch_episodes": batch, "jobs": copies, "wall_s": walls,
                     "median_wall_s": median, "wall_per_panel_s": median / copies,
                     "successes": successes}  # fmt: skip
        log(f"{key}: median {median:.1f} s over {repeats} runs ({', '.join(f'{w:.1f}' for w in walls)}), "
            f"successes {successes}")  # fmt: skip
    first = next(iter(runs))

    def per_panel(key: str) -> list[float]:
        return [wall / runs[key]["jobs"] for wall in runs[key]["wall_s"]]

    speedup = {key: paired_ratio(per_panel(first), per_panel(key)) for key in runs}
    return {"policy": str(policy), "task": task, "episodes": episodes, "seed": seed, "max_steps": max_steps,
            "runs": runs, "speedup": speedup, "cpus": os.cpu_count()}  # fmt: skip


# --- where a panel's time goes ------------------------------------------------------------------


class Stopwatch:
    """Seconds and calls spent in the functions it wraps."""

    def __init__(self) -> None:
        self.seconds, self.calls = 0.0, 0

    def wrap(self, fn):
        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - start
                self.calls += 1

        return timed


def panel_profile(
    policy: str | os.PathLike,
    task: str,
    episodes: int = 16,
    seed: int = 301,
    batch_episodes: int = 16,
    max_steps: int | None = None,
    scale: str = "default",
    sampler: str | None = None,
    onednn: bool = False,
    sampler_steps: int | None = None,
) -> dict[str, Any]:
    """One fresh panel in this process (one torch thread, as the DAG's eval jobs), with the policy's
    `act` and every env's work timed (env_step_s: its `advance` calls, one per env step, and its
    `observe` calls, at reset and where a plan reads them): the panel's env steps per second against
    the env's own rate inside it (env steps / env_step_s), and the policy's share of the wall time. Episodes stop
    at `max_steps` (default: the scale's sim.max_steps of the task). Levers, measured here and not
    used by the pipeline: `sampler` and `sampler_steps` override the checkpoint's eval.sampler and
    eval.steps; `onednn` computes the policy's linear layers with oneDNN
    (alter.benchmarks.onednn_linears: other rounding, so the episodes are not those of the default
    path)."""
    import torch

    from alter.checkpoints import load_policy
    from alter.config import load_config
    from alter.envs import make
    from alter.panels import evaluate_panel

    torch.set_num_threads(1)
    max_steps = max_steps or load_config(scale)["sim"]["max_steps"][task]
    act, step, observe = Stopwatch(), Stopwatch(), Stopwatch()

    def timed_policy(path):
        loaded = load_policy(path)
        if onednn:
            from alter.benchmarks import onednn_linears

            stack.enter_context(onednn_linears(loaded))
        loaded.act = act.wrap(loaded.act)
        return loaded

    def timed_env(name, **kwargs):
        env = make(name, **kwargs)
        # the env's work: its steps (the rollout advances it) and the observations it forms (at reset
        # and where a plan reads them); AlterEnv.step calls the two wrapped methods, so none counts twice
        env.advance = step.wrap(env.advance)
        env.observe = observe.wrap(env.observe)
        return env

    sampling = load_policy(policy).eval_config.replace(max_steps=max_steps)
    if sampler is not None:
        sampling = sampling.replace(sampler=sampler)
    if sampler_steps is not None:
        sampling = sampling.replace(steps=sampler_steps)
    with tempfile.TemporaryDirectory() as scratch, contextlib.ExitStack() as stack:
        start = time.perf_counter()
        report = evaluate_panel(
            str(policy), task, episodes, seed, out=Path(scratch) / "panel.json", sampling=sampling,
            make_env=timed_env, load_policy=timed_policy, progress=False, batch_episodes=batch_episodes,
        )  # fmt: skip
        wall = time.perf_counter() - start
    env_steps = sum(episode["length"] for episode in report["per_episode"])
    env_s = step.seconds + observe.seconds
    return {
        "policy": str(policy), "task": task, "episodes": episodes, "seed": seed, "max_steps": max_steps,
        "sampler": sampling.sampler, "sampler_steps": sampling.steps, "onednn": onednn,
        "batch_episodes": batch_episodes, "successes": report["successes"], "env_steps": env_steps,
        "wall_s": wall, "policy_s": act.seconds, "policy_calls": act.calls, "env_step_s": env_s,
        "env_step_calls": step.calls, "env_observe_s": observe.seconds, "env_observe_calls": observe.calls,
        "other_s": wall - act.seconds - env_s,
        "panel_steps_per_s": env_steps / wall,
        "env_steps_per_s_inside": env_steps / env_s if env_s else None,
        "panel_over_env_rate": env_s / wall,
        "policy_share": act.seconds / wall,
        "ms_per_act_call": 1000 * act.seconds / max(act.calls, 1),
    }  # fmt: skip
