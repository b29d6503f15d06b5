"""`alter bench gpu-check` (`make gpu-check`): the one prepared measurement of a GPU, a few minutes long.

    report = gpu_check("paper", device="cuda")      # results/bench/gpu.json
    report = gpu_check("smoke", device="cpu", quick=True)  # the same code path in seconds (the tests)

On synthetic data with the scale's observation shapes and a freshly initialised policy of the scale's
model (nothing trained, nothing read from disk), it measures:

- training steps/s of the base, ALTER with head L and FS matched to L, each with the real loop
  (alter.train.train: loss, AdamW, EMA, prefetch, bf16 autocast per train.amp) at the scale's batch
  (train.batch_size; adapt.collab_batch + adapt.replay_batch): `warmup` steps, then `timed` steps;
  a loss row per step, so every step ends in a host sync and the time is the GPU's;
- action-chunk latency of the base and of ALTER-L with the scale's sampler (eval.sampler, eval.steps),
  one agent per call and two (a two-arm round);
- one short two-arm panel (alter.panels.evaluate_panel, `panel_episodes` in lockstep, a short cap) of
  the fresh ALTER-L policy on the device, with the simulation and rendering on the CPU: its wall time
  and env steps/s (its successes mean nothing: the policy is untrained);
- peak GPU memory (torch.cuda.max_memory_allocated) of each part and of all.

`alter bench gpu-estimate --rates results/bench/gpu.json` turns the training rates into GPU-hours.
`quick` shrinks the batches (8 rows), steps and panel so the whole path runs on a CPU in seconds; its
rates are not the scale's and gpu-estimate refuses them.
"""

import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

import torch

from alter.devices import resolve_device, uses_autocast
from alter.errors import AlterError
from alter.study import ALTER, COLLAB_TASK, FS, PRIMARY_SIZE

DEFAULT_RATES = "results/bench/gpu.json"  # where `make gpu-check` writes, and gpu-estimate looks
MEASURED_RUNS = {"base": ("base", None), "ALTER_L": (ALTER, PRIMARY_SIZE), "FS_L": (FS, PRIMARY_SIZE)}
QUICK_BATCH = 8  # rows per step with --quick (adaptation: 4 two-arm + 4 replay)


def env_model(scale: str):
    """The scale's model with the env's observation sizes, as pretraining sizes it from the demos."""
    from alter.envs import PROPRIO_DIM, STATE_DIM
    from alter.pretrain import scale_model

    return scale_model(scale, STATE_DIM, PROPRIO_DIM)


def _peak_memory(device: torch.device) -> int | None:
    return torch.cuda.max_memory_allocated(device) if device.type == "cuda" else None


def _reset_peak(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)


def _timed_training(policy, loss_fn, sample_batch, config, device, out, warmup: int, timed: int, **kwargs):
    """Train for warmup + timed + 2 steps with the real loop; the seconds of steps warmup ..
    warmup + timed - 1, from the start of the first to that of the next (each step asks for the
    batch after its own as it starts: the prefetch; the last step asks for none)."""
    from alter.train import train

    config = config.replace(steps=warmup + timed + 2, checkpoint_every=10**9, log_every=1)
    starts: dict[int, float] = {}

    def timed_batch(step: int):
        starts[step - 1] = time.perf_counter()  # batch k + 1 is drawn when step k starts
        return sample_batch(step)

    train(policy, loss_fn, timed_batch, config, out, progress=False, device=device, **kwargs)
    return starts[warmup + timed] - starts[warmup]


def _training_rates(scale: str, device, scratch: Path, warmup: int, timed: int, quick: bool) -> dict:
    """Steps/s of the base, ALTER-L and FS-L at the scale's batches (QUICK_BATCH with `quick`)."""
    from alter.benchmarks import synthetic_data
    from alter.checkpoints import save_policy
    from alter.data.sampler import ChunkSampler
    from alter.methods import adapt_config, batch_sampler, build_model, get_method, method_loss
    from alter.models.config import get_scale
    from alter.pretrain import base_denoising_loss, build_policy

    settings, model, adapt = get_scale(scale), env_model(scale), adapt_config(scale)
    if quick:
        adapt = adapt.replace(collab_batch=QUICK_BATCH // 2, replay_batch=QUICK_BATCH // 2)
    data = synthetic_data(model)
    torch.manual_seed(0)
    base = build_policy(model, settings.eval, ChunkSampler(data.replay, model.horizon))
    save_policy(base, scratch / "base")
    rates = {}
    for key, (name, size) in MEASURED_RUNS.items():
        _reset_peak(device)
        if name == "base":
            config = settings.train.replace(batch_size=QUICK_BATCH) if quick else settings.train
            sampler = ChunkSampler(data.replay, model.horizon)

            def sample_batch(step, sampler=sampler, rows=config.batch_size):
                batch = sampler.sample(rows, seed=[0, step])
                return {k: v for k, v in batch.items() if k not in ("stream", "t")}

            policy, loss, extra = base, base_denoising_loss(config), {}
        else:
            method = get_method(name)
            built = build_model(method, scratch / "base", size, data, 0, adapt.zero_head_inputs)
            config = adapt.train_config(settings.train, method, 1)
            sample_batch = batch_sampler(method, data, model.horizon, adapt, seed=0)
            policy, loss = built.policy, method_loss(method, config, adapt.retention_weight)
            extra = {"trainable": built.trainable, "checkpoint_tensors": built.checkpoint_tensors}
        seconds = _timed_training(
            policy, loss, sample_batch, config, device, scratch / "runs" / key, warmup, timed, **extra
        )
        trainable = extra.get("trainable") or list(policy.parameters())
        policy.to("cpu")  # off the GPU before the next part's peak memory is measured
        rates[key] = {
            "batch": config.batch_size,
            "warmup_steps": warmup,
            "steps_timed": timed,
            "s_per_step": seconds / timed,
            "steps_per_s": timed / seconds,
            "samples_per_s": timed * config.batch_size / seconds,
            "trainable_parameters": sum(p.numel() for p in trainable),
            "autocast": "bf16" if uses_autocast(device, config.amp) else None,
            "peak_memory_bytes": _peak_memory(device),
        }
    return rates


def _mean_ms(fn, repeats: int) -> float:
    start = time.perf_counter()
    for _ in range(repeats):
        fn()  # act() returns numpy: each call ends in a host sync
    return (time.perf_counter() - start) / repeats * 1e3


def _chunk_latency(scale: str, device, scratch: Path, repeats: int) -> dict:
    """Milliseconds per action chunk of the fresh base and ALTER-L (one agent; two agents per call)."""
    from alter.checkpoints import fresh_adapted_policy, load_policy
    from alter.models.config import get_scale
    from alter.models.edm import denoiser_calls
    from alter.models.sizing import head_config

    sampling = get_scale(scale).eval
    base = load_policy(scratch / "base", device=device)
    alter = fresh_adapted_policy(scratch / "base", head_config(base.model_config, "L")).to(device).eval()
    from alter.benchmarks import synthetic_streams

    stream = synthetic_streams(base.model_config, episodes=1, length=2)[0]
    single = [{k: v[0] for k, v in stream.obs.items()}]
    pair = [single[0], {k: v[1] for k, v in stream.obs.items()}]
    out = {}
    for key, policy in (("base", base), ("ALTER_L", alter)):
        _reset_peak(device)
        policy.act(single, generator=0)  # warm-up
        out[key] = {
            "chunk_ms": _mean_ms(lambda p=policy: p.act(single, generator=0), repeats),
            "two_agent_chunk_ms": _mean_ms(lambda p=policy: p.act(pair, generator=0), repeats),
            "repeats": repeats,
            "peak_memory_bytes": _peak_memory(device),
        }
    calls = denoiser_calls(sampling.sampler, sampling.steps)
    return {
        "sampler": sampling.sampler,
        "sampler_steps": sampling.steps,
        "denoiser_calls_per_chunk": calls,
        **out,
    }


def _short_panel(device, scratch: Path, episodes: int, cap: int) -> dict:
    """One two-arm panel of the fresh ALTER-L policy on `device` (env steps on the CPU), `episodes` in
    lockstep, each stopped at `cap` steps."""
    from alter.checkpoints import fresh_adapted_policy, load_policy, save_policy
    from alter.models.sizing import head_config
    from alter.panels import evaluate_panel

    base = load_policy(scratch / "base")
    save_policy(
        fresh_adapted_policy(scratch / "base", head_config(base.model_config, "L")), scratch / "alter"
    )
    sampling = base.eval_config.replace(max_steps=cap)
    _reset_peak(device)
    start = time.perf_counter()
    report = evaluate_panel(
        scratch / "alter", COLLAB_TASK, episodes, 0, out=scratch / "panel.json", sampling=sampling,
        load_policy=partial(load_policy, device=device), progress=False, batch_episodes=episodes,
    )  # fmt: skip
    wall = time.perf_counter() - start
    steps = sum(episode["length"] for episode in report["per_episode"])
    return {
        "task": COLLAB_TASK,
        "policy": "ALTER-L, freshly initialised (untrained: its successes mean nothing)",
        "episodes": episodes,
        "batch_episodes": episodes,
        "max_steps": cap,
        "env_steps": steps,
        "wall_s": wall,
        "env_steps_per_s": steps / wall,
        "successes": report["successes"],
        "peak_memory_bytes": _peak_memory(device),
    }


def gpu_check(
    scale: str = "paper",
    device: str = "auto",
    quick: bool = False,
    warmup: int = 5,
    timed: int = 20,
    latency_repeats: int = 10,
    panel_episodes: int = 4,
    panel_cap: int = 150,
    log=print,
) -> dict[str, Any]:
    """The report of `alter bench gpu-check` (see the module docstring), without package versions."""
    device = resolve_device(device)
    if quick:
        warmup, timed, latency_repeats, panel_episodes, panel_cap = 1, 2, 2, 2, 20
    if min(warmup, timed, latency_repeats, panel_episodes, panel_cap) < 1:
        raise AlterError(
            "gpu-check: --warmup, --timed, --latency-repeats, --panel-episodes, --panel-cap >= 1"
        )
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    start = time.perf_counter()
    report: dict[str, Any] = {
        "scale": scale,
        "quick": quick,
        "device": str(device),
        "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
    }
    with tempfile.TemporaryDirectory() as folder:
        scratch = Path(folder)
        report["train"] = _training_rates(scale, device, scratch, warmup, timed, quick)
        for key, rate in report["train"].items():
            log(f"train {key}: {rate['steps_per_s']:.2f} steps/s at batch {rate['batch']} "
                f"({rate['samples_per_s']:.0f} samples/s)")  # fmt: skip
        report["latency"] = _chunk_latency(scale, device, scratch, latency_repeats)
        for key in ("base", "ALTER_L"):
            log(f"latency {key}: {report['latency'][key]['chunk_ms']:.1f} ms per chunk")
        report["panel"] = _short_panel(device, scratch, panel_episodes, panel_cap)
        log(f"panel: {report['panel']['env_steps']} env steps in {report['panel']['wall_s']:.1f} s")
    if device.type == "cuda":
        report["peak_memory_bytes"] = torch.cuda.max_memory_allocated(device)
    else:
        report["peak_memory_bytes"] = None
    report["wall_s"] = time.perf_counter() - start
    return report


def measured_rates(path: str | Path, scale: str) -> dict[str, Any]:
    """The training rates of a gpu-check report, for gpu-estimate: {run key: samples/s}, with where they
    came from. A report of another scale, or of --quick (not the scale's batches), is refused."""
    from alter.io import read_json

    report = read_json(path)
    if report.get("scale") != scale:
        raise AlterError(f"{path}: measured at scale {report.get('scale')!r}, not {scale!r}; rerun "
                         f"`alter bench gpu-check --scale {scale}` or pass --rates ''")  # fmt: skip
    if report.get("quick"):
        raise AlterError(f"{path}: a --quick check (batches of {QUICK_BATCH}); rerun it without --quick")
    try:
        rates = {key: float(report["train"][key]["samples_per_s"]) for key in MEASURED_RUNS}
    except (KeyError, TypeError, ValueError) as error:
        raise AlterError(f"{path}: no train.{error} rate; not written by alter bench gpu-check") from None
    return {
        "file": str(path),
        "device": report.get("device"),
        "gpu": report.get("gpu"),
        "samples_per_s": rates,
    }
