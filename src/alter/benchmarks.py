"""Speed measurements of the policy and of the adaptation methods on synthetic data (`alter bench`).

- `benchmark_policy`: training samples/s of the base (the real loop) and inference latency, with
  ALTER's chunk latency for heads of the given sizes.
- `benchmark_methods`: training samples/s of each adaptation method at a scale.
- `benchmark_loader`: samples/s of the training data path (chunk sampling, tensors, the copy to the
  device), with and without the loop's background prefetch thread and pinned memory.
- `synthetic_streams` / `synthetic_data`: random in-memory streams with a model's observation shapes.
"""

import contextlib
import dataclasses
import functools
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from alter.checkpoints import save_policy
from alter.cost import paired_ratio
from alter.data.sampler import ACTION_DIM, ChunkSampler, Stream
from alter.methods import (
    AdaptationData,
    AdaptConfig,
    adapt_config,
    batch_sampler,
    build_model,
    get_method,
    method_loss,
)
from alter.models import edm
from alter.models.config import EvalConfig, ModelConfig, TrainConfig, get_scale
from alter.policy import AdaptedPolicy, DiffusionPolicy
from alter.pretrain import base_denoising_loss, build_policy, scale_model
from alter.study import COLLAB_TASK, METHODS, PRIMARY_SIZE
from alter.train import TrainResult, device_batch, pinned_batch, to_tensors, train


def synthetic_streams(model: ModelConfig, episodes: int = 8, length: int = 100, seed: int = 0):
    """Random in-memory streams with the model's observation shapes."""
    rng = np.random.default_rng(seed)
    streams = []
    for index in range(episodes):
        obs = {}
        if "state" in model.obs_keys:
            obs["state"] = rng.normal(size=(length, model.state_dim)).astype(np.float32)
        if "proprio" in model.obs_keys:
            obs["proprio"] = rng.normal(size=(length, model.proprio_dim)).astype(np.float32)
        if "rgb" in model.obs_keys:
            size = model.image_size
            obs["rgb"] = rng.integers(0, 256, (length, size, size, 3), dtype=np.uint8)
        actions = rng.uniform(-1, 1, (length, ACTION_DIM)).astype(np.float32)
        streams.append(Stream("bench", f"m{index % 2}", f"bench:{index}", 0, obs, actions))
    return streams


BATCHED_CHUNKS = 16  # observations per act() call in the batched latency figure


def _gflop(fn) -> float:
    """GFLOP of one call of `fn`: torch's FlopCounterMode, which counts the matrix products (linear
    layers, attention, convolutions), the bulk of a denoiser call; elementwise work is left out."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops() / 1e9


def _mean_ms(fn, repeats: int) -> float:
    """Milliseconds per call of `fn`, the mean of `repeats` calls."""
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats * 1e3


def _alternating_ratio(first, second, repeats: int, rounds: int = 5) -> tuple[float, float, float]:
    """(ms per call of `first`, of `second`, and second / first), from `rounds` alternating rounds of
    `repeats` calls each: the medians over the rounds, the ratio the median of each round's own, so
    that a machine whose speed drifts between rounds still compares neighbours."""
    firsts, seconds = [], []
    for _ in range(rounds):
        firsts.append(_mean_ms(first, repeats))
        seconds.append(_mean_ms(second, repeats))
    return float(np.median(firsts)), float(np.median(seconds)), paired_ratio(seconds, firsts)


def _page_faults(fn, repeats: int) -> float:
    """Minor page faults of this process per call of `fn` (fresh pages the kernel had to map): what
    glibc's malloc settings change (alter.cli.keep_freed_memory)."""
    import resource

    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(repeats):
        fn()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / repeats


def _onednn_forward(layer: torch.nn.Linear, x: torch.Tensor) -> torch.Tensor:
    rows = x.reshape(-1, x.shape[-1])
    y = torch.ops.mkldnn._linear_pointwise(rows, layer.weight, layer.bias, "none", [], "")
    return y.reshape(*x.shape[:-1], layer.out_features)


@contextlib.contextmanager
def onednn_linears(module: torch.nn.Module):
    """Every nn.Linear of `module` computed by oneDNN (torch.ops.mkldnn._linear_pointwise) instead of
    torch's default CPU product (MKL's sgemm in the CPU wheels) while the block runs; yields how many.
    A measurement of that lever (`alter bench policy`), not a path the pipeline takes: its sums run
    in another order, so its numbers differ in the last bits."""
    linears = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
    for layer in linears:
        layer.forward = functools.partial(_onednn_forward, layer)
    try:
        yield len(linears)
    finally:
        for layer in linears:
            del layer.forward  # the class's own forward again


def _onednn_lever(policy: DiffusionPolicy, crowd: list[dict[str, Any]], repeats: int) -> dict[str, Any]:
    """Milliseconds of the batched chunks with every linear layer on oneDNN; {} without oneDNN. (On
    this bench's barely trained policy the actions hardly depend on the layers; `alter bench
    panel-profile --onednn` runs the lever on a real policy's panel.)"""
    if not torch.backends.mkldnn.is_available() or next(policy.parameters()).device.type != "cpu":
        return {}
    with onednn_linears(policy):
        policy.act(crowd, generator=0)  # warm-up
        crowd_ms = _mean_ms(lambda: policy.act(crowd, generator=0), repeats)
    return {f"chunks_x{BATCHED_CHUNKS}_ms_onednn": crowd_ms}


def _time_training(
    policy: DiffusionPolicy,
    sampler: ChunkSampler,
    train_config: TrainConfig,
    train_steps: int,
    batch_size: int,
    threads: int | None,
) -> tuple[TrainResult, float]:
    """Train `policy` with the real loop for train_steps + 3 steps: (its TrainResult, the seconds of
    steps 1 .. train_steps, from when each step's batch was requested)."""
    config = train_config.replace(
        steps=train_steps + 3, batch_size=batch_size, checkpoint_every=10**9, log_every=1
    )
    starts: dict[int, float] = {}

    def sample_batch(step: int) -> dict[str, np.ndarray]:
        starts[step - 1] = time.perf_counter()  # batch k + 1 is prefetched when step k starts
        batch = sampler.sample(batch_size, seed=[0, step])
        return {k: v for k, v in batch.items() if k not in ("stream", "t")}

    with tempfile.TemporaryDirectory() as scratch:
        result = train(
            policy,
            base_denoising_loss(config),
            sample_batch,
            config,
            scratch,
            progress=False,
            threads=threads,
        )
    train_seconds = starts[train_steps + 1] - starts[1]  # steps 1 .. train_steps (step 0 warms up)
    return result, train_seconds


def _time_base_inference(
    policy: DiffusionPolicy,
    model: ModelConfig,
    sampling: EvalConfig,
    single: list[dict[str, Any]],
    pair: list[dict[str, Any]],
    crowd: list[dict[str, Any]],
    act_repeats: int,
) -> dict[str, Any]:
    """The base policy's inference latency: encoder, one denoiser call, a chunk for one agent, for
    two and for BATCHED_CHUNKS at once (milliseconds)."""
    policy.act(single, generator=0)  # warm-up
    with torch.no_grad():
        tensors = policy.stack_observations(single)
        context = policy.network.cache_keys_values(policy.encode(tensors))  # as the sampler calls it
        x = torch.randn(1, model.horizon, model.action_dim)
        sigma = torch.ones(1)
        encode_ms = _mean_ms(lambda: policy.encode(tensors), act_repeats)
        call_ms = _mean_ms(lambda: policy.denoiser(x, sigma, context), act_repeats * 5)
    chunk_ms = _mean_ms(lambda: policy.act(single, generator=0), act_repeats)
    pair_ms = _mean_ms(lambda: policy.act(pair, generator=0), act_repeats)
    crowd_ms = _mean_ms(lambda: policy.act(crowd, generator=0), max(3, act_repeats // 4))
    crowd_gflop = _gflop(lambda: policy.act(crowd, generator=0))
    crowd_faults = _page_faults(lambda: policy.act(crowd, generator=0), 3)
    return {
        "sampler": sampling.sampler,
        "sampler_steps": sampling.steps,
        "denoiser_calls_per_chunk": edm.denoiser_calls(sampling.sampler, sampling.steps),
        "encode_ms": encode_ms,
        "denoiser_call_ms": call_ms,
        "chunk_ms": chunk_ms,
        "two_agent_chunks_ms": pair_ms,
        f"chunks_x{BATCHED_CHUNKS}_ms": crowd_ms,
        # the matrix products of the batched chunks and the rate they ran at (GFLOP/s)
        f"chunks_x{BATCHED_CHUNKS}_gflop": crowd_gflop,
        f"chunks_x{BATCHED_CHUNKS}_gflop_per_s": crowd_gflop / (crowd_ms / 1e3),
        f"chunks_x{BATCHED_CHUNKS}_page_faults": crowd_faults,
        **_onednn_lever(policy, crowd, max(3, act_repeats // 4)),
    }


def _time_alter_head(
    policy: DiffusionPolicy,
    model: ModelConfig,
    sampling: EvalConfig,
    size: str,
    single: list[dict[str, Any]],
    pair: list[dict[str, Any]],
    crowd: list[dict[str, Any]],
    base: dict[str, Any],
    act_repeats: int,
) -> dict[str, Any]:
    """ALTER's chunk latency: the same base plus a coordination head of `size`, against the base's
    latencies `base` (`_time_base_inference`)."""
    from alter.models.sizing import head_config

    alter_policy = AdaptedPolicy(model, head_config(model, size), sampling)
    alter_policy.load_state_dict(policy.state_dict(), strict=False)
    alter_policy.eval()
    alter_policy.act(single, generator=0)  # warm-up
    # the latency ratio from calls of the two policies in alternating rounds (a single chunk is
    # short enough for the machine's drift between two separate measurements to move it)
    base_ms, alter_ms, alter_vs_base = _alternating_ratio(
        lambda: policy.act(single, generator=0),
        lambda p=alter_policy: p.act(single, generator=0),
        max(1, act_repeats // 4),
    )
    alter_pair_ms = _mean_ms(lambda p=alter_policy: p.act(pair, generator=0), act_repeats)
    alter_crowd_ms = _mean_ms(lambda p=alter_policy: p.act(crowd, generator=0), max(3, act_repeats // 4))
    alter_gflop = _gflop(lambda p=alter_policy: p.act(crowd, generator=0))
    base_gflop = base[f"chunks_x{BATCHED_CHUNKS}_gflop"]
    return {
        "trainable_parameters": sum(p.numel() for p in alter_policy.head.parameters()),
        "chunk_ms": alter_ms,
        "two_agent_chunks_ms": alter_pair_ms,
        "chunk_ms_vs_base": alter_vs_base,
        "base_chunk_ms_alternating": base_ms,
        f"chunks_x{BATCHED_CHUNKS}_ms": alter_crowd_ms,
        f"chunks_x{BATCHED_CHUNKS}_ms_vs_base": alter_crowd_ms / base[f"chunks_x{BATCHED_CHUNKS}_ms"],
        f"chunks_x{BATCHED_CHUNKS}_gflop": alter_gflop,
        f"chunks_x{BATCHED_CHUNKS}_gflop_per_s": alter_gflop / (alter_crowd_ms / 1e3),
        # the latency ratio if the head's products ran at the base's rate: what its FLOPs alone cost
        f"chunks_x{BATCHED_CHUNKS}_gflop_vs_base": alter_gflop / base_gflop,
        **_onednn_lever(alter_policy, crowd, max(3, act_repeats // 4)),
    }


def benchmark_policy(
    model: ModelConfig,
    train_config: TrainConfig,
    sampling: EvalConfig,
    train_steps: int,
    batch_size: int,
    act_repeats: int = 20,
    threads: int | None = None,
    head_sizes: Sequence[str] = (),
) -> dict[str, Any]:
    """Training samples/s (the real loop: loss, AdamW, EMA, prefetch) and inference latency on this CPU;
    with `head_sizes`, ALTER's chunk latency with a head of each size on the same base."""
    from alter.models.dit import parameter_breakdown

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    sampler = ChunkSampler(synthetic_streams(model), model.horizon)
    policy = build_policy(model, sampling, sampler)
    result, train_seconds = _time_training(policy, sampler, train_config, train_steps, batch_size, threads)
    policy.eval()
    obs = sampler.sample(2, seed=1)
    single = [{k: obs[k][0] for k in model.obs_keys}]
    pair = [single[0], {k: obs[k][1] for k in model.obs_keys}]
    # many episodes' agents in one call: per-call overheads amortise, FLOPs dominate
    crowd = [single[0]] * BATCHED_CHUNKS
    inference = _time_base_inference(policy, model, sampling, single, pair, crowd, act_repeats)
    adapted = {}
    for size in head_sizes:  # ALTER: the same base plus a coordination head of each size
        adapted[size] = _time_alter_head(
            policy, model, sampling, size, single, pair, crowd, inference, act_repeats
        )
    return {
        "parameters": parameter_breakdown(policy.network),
        "train": {
            "batch_size": batch_size,
            "steps_timed": train_steps,
            "samples_per_s": train_steps * batch_size / train_seconds,
            "s_per_step": train_seconds / train_steps,
            # share of the loop's wall time not spent blocked on the prefetched batch (target >= 0.9)
            "compute_fraction": 1.0 - result.data_wait_s / result.wall_time_s,
            "data_wait_ms_per_step": 1e3 * result.data_wait_s / (train_steps + 3),
        },
        "inference": inference,
        "alter_inference": adapted,
        "threads": torch.get_num_threads(),
    }


def synthetic_data(model, episodes: int = 8, length: int = 100, seed: int = 0) -> AdaptationData:
    """In-memory two-arm and single-arm streams with the model's observation shapes."""
    pairs = zip(
        synthetic_streams(model, episodes, length, seed),
        synthetic_streams(model, episodes, length, seed + 1),
        strict=True,
    )
    collab = []
    for index, (first, second) in enumerate(pairs):
        name = f"collab:demo_{index}"
        collab += [dataclasses.replace(first, task=COLLAB_TASK, episode=name, agent=0),
                   dataclasses.replace(second, task=COLLAB_TASK, episode=name, agent=1)]  # fmt: skip
    replay = [dataclasses.replace(s, task="replay", episode=f"replay:demo_{i}")
              for i, s in enumerate(synthetic_streams(model, episodes, length, seed + 2))]  # fmt: skip
    return AdaptationData(collab, replay, "synthetic", ["synthetic"], [episodes])


def benchmark_methods(
    scale: str,
    methods: Sequence[str] = tuple(METHODS),
    size: str = PRIMARY_SIZE,
    steps: int = 20,
    threads: int | None = None,
    config: AdaptConfig | None = None,
    rounds: int = 3,
) -> dict[str, Any]:
    """Training samples/s of each method at a scale (the real loop: loss, AdamW, EMA, prefetch), on
    synthetic data with the env's observation sizes and a random base of the scale's config. The
    methods take turns in each of `rounds` rounds (a fresh run of `steps` timed steps each time):
    s_per_step is the median over the rounds, and `vs_first` the median of each round's own ratio
    to the first method's, which a machine whose speed drifts between rounds leaves comparable."""
    from alter.provenance import package_versions

    if threads:
        torch.set_num_threads(threads)
    config = config or adapt_config(scale)
    scale_config = get_scale(scale)
    model = scale_model(scale)
    data = synthetic_data(model)
    report: dict[str, Any] = {"scale": scale, "size": size, "threads": torch.get_num_threads(),
                              "adapt": config.to_dict(), "versions": package_versions(), "methods": {}}  # fmt: skip
    seconds: dict[str, list[float]] = {name: [] for name in methods}
    counts: dict[str, tuple[int, int, int]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        torch.manual_seed(0)
        base = build_policy(model, scale_config.eval, ChunkSampler(data.replay, model.horizon))
        save_policy(base, Path(scratch) / "base")
        for round_ in range(rounds):
            for name in methods:
                method = get_method(name)
                built = build_model(method, Path(scratch) / "base", size, data, 0, config.zero_head_inputs)
                train_config = config.train_config(scale_config.train, method, steps + 3).replace(
                    checkpoint_every=10**9, log_every=1
                )
                sampler = batch_sampler(method, data, model.horizon, config, seed=0)
                starts: dict[int, float] = {}

                def sample_batch(step: int, sampler=sampler, starts=starts) -> dict[str, np.ndarray]:
                    starts[step - 1] = time.perf_counter()  # batch k + 1 is drawn when step k starts
                    return sampler(step)

                out = Path(scratch) / f"{name}-{round_}"
                train(built.policy, method_loss(method, train_config, config.retention_weight), sample_batch,
                      train_config, out, trainable=built.trainable, progress=False, threads=threads,
                      checkpoint_tensors=built.checkpoint_tensors)  # fmt: skip
                seconds[name].append((starts[steps + 1] - starts[1]) / steps)
                counts[name] = (
                    train_config.batch_size,
                    sum(p.numel() for p in built.trainable),
                    sum(p.numel() for p in built.policy.parameters()),
                )
    first = methods[0]
    for name in methods:
        batch, trainable, total = counts[name]
        per_step = statistics.median(seconds[name])
        report["methods"][name] = {
            "batch": batch,
            "s_per_step": per_step,
            "s_per_step_rounds": seconds[name],
            "vs_first": paired_ratio(seconds[name], seconds[first]),
            "samples_per_s": batch / per_step,
            "trainable": trainable,
            "total": total,
            "steps_timed": steps,
            "rounds": rounds,
        }
    return report


# --- the training data path ------------------------------------------------------------------


def _batches_per_s(
    produce: Callable[[int], Any], consume: Callable[[Any], Any], batches: int, prefetch: bool
) -> float:
    """Batches per second through `consume(produce(k))` in a loop doing nothing else: `produce` called
    in the loop's thread, or (`prefetch`) one batch ahead in a background thread, as alter.train.train
    draws them; `consume` always in the loop's thread (the copy to the device)."""
    consume(produce(0))  # warm-up: first-touch allocations
    start = time.perf_counter()
    if not prefetch:
        for k in range(1, batches + 1):
            consume(produce(k))
    else:
        with ThreadPoolExecutor(max_workers=1) as pool:
            upcoming = pool.submit(produce, 1)
            for k in range(1, batches + 1):
                ready = upcoming.result()
                upcoming = pool.submit(produce, k + 1) if k < batches else None
                consume(ready)
    return batches / (time.perf_counter() - start)


def benchmark_loader(
    model: ModelConfig,
    batch_size: int = 256,
    batches: int = 100,
    episodes: int = 8,
    length: int = 100,
    device: str | torch.device = "cpu",
    threads: int | None = None,
) -> dict[str, Any]:
    """Samples/s of the training data path on synthetic episodes of `model`'s observation shapes (the
    paper scale: 128 x 128 RGB and proprio): ChunkSampler.sample (hierarchical draw, action-chunk
    gather) -> tensors -> the training device, as alter.train.train runs it, in four ways:

        sync             sample + tensors + copy in the loop's own thread
        prefetch         sample + tensors drawn one batch ahead in the background thread, the copy in
                         the loop (what train does on the CPU)
        sync_pinned      sample + pinned tensors + non-blocking copy to the GPU (CUDA only)
        prefetch_pinned  the pinned path with the prefetch thread (what train does on CUDA)

    A copy to a GPU is timed to its completion (torch.cuda.synchronize per batch). A CPU-only torch
    cannot pin memory, and on the CPU there is nothing to copy: the pinned paths are then null, with
    the reason. The rate it must feed: the GPU training rate that `alter bench gpu-check` measures
    (results/bench/gpu.json, `train.base.samples_per_s`, ~steps/s x batch); `alter bench loader`
    adds that comparison when the file exists."""
    if threads:
        torch.set_num_threads(threads)
    device = torch.device(device)
    sampler = ChunkSampler(synthetic_streams(model, episodes, length), model.horizon)

    def draw(step: int) -> dict[str, np.ndarray]:
        batch = sampler.sample(batch_size, seed=[0, step])
        return {k: v for k, v in batch.items() if k not in ("stream", "t")}

    def on_device(batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        moved = device_batch(batch, device)  # as the loop moves it (non-blocking from pinned memory)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return moved

    host = lambda k: to_tensors(draw(k))  # noqa: E731
    pinned = lambda k: pinned_batch(draw(k))  # noqa: E731
    rates: dict[str, float | None] = {
        "sync": _batches_per_s(host, on_device, batches, False) * batch_size,
        "prefetch": _batches_per_s(host, on_device, batches, True) * batch_size,
        "sync_pinned": None,
        "prefetch_pinned": None,
    }
    reason = "pinned memory speeds copies to a GPU; this run's device is the CPU"
    if device.type == "cuda":
        rates["sync_pinned"] = _batches_per_s(pinned, on_device, batches, False) * batch_size
        rates["prefetch_pinned"] = _batches_per_s(pinned, on_device, batches, True) * batch_size
        reason = None
    example = draw(0)
    return {
        "device": str(device),
        "batch_size": batch_size,
        "batches_timed": batches,
        "synthetic_episodes": episodes,
        "episode_length": length,
        "bytes_per_batch": int(sum(v.nbytes for v in example.values())),
        "shapes": {k: list(v.shape) for k, v in example.items()},
        "samples_per_s": rates,
        "pinned_unavailable": reason,
        "threads": torch.get_num_threads(),
    }
