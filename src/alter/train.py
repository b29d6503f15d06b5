"""One training loop for every method: base pretraining, the coordination head, the baselines.

    train(model, loss_fn, sample_batch, config, out_dir, trainable=..., checkpoint_config=...)

- `loss_fn(model, batch, generator) -> scalar`: what is minimised (pluggable per method);
  `generator` is a torch.Generator seeded from (seed, step) for every random draw of the step.
- `sample_batch(step) -> dict of numpy arrays or tensors`: must be a pure function of the step
  (e.g. `sampler.sample(n, seed=[seed, step])`), so the batch of step k + 1 is drawn in a background
  thread while step k trains, and a resumed run sees exactly the batches it would have seen.
- `trainable`: the parameters AdamW updates (default: all with requires_grad); the rest stay frozen.
- `checkpoint_tensors(ema) -> dict`: what the EMA checkpoints and model.safetensors hold (default:
  the whole state_dict; the coordination head writes only its own tensors and references the base).

AdamW (constant lr as in the paper, or linear warm-up + cosine decay for short CPU runs; weight decay), gradient clipping by global norm, an EMA of the weights.
Every `checkpoint_every` steps and at the end, in `out_dir`:

    checkpoints/ema_{step:07d}.safetensors   EMA weights; the JSON config rides in the metadata
    config.json                              the same config (loads the checkpoint without code)
    train_state.pt                           model, EMA, optimiser, step, RNG: resumes a killed run
    loss.csv                                 step, loss, grad_norm, samples_per_s, elapsed_s
and at the end model.safetensors (final EMA weights) and train.json (summary). Every file is written
atomically; a rerun after the end does nothing, a rerun after a kill resumes from train_state.pt and
ends at the same step with the same weights as an uninterrupted run.

Checksums (alter.integrity): a safetensors checkpoint (alter.checkpoints.save_weights) carries
`content_sha256` in its metadata (its tensors and config), train_state.pt a `sha256` of everything it holds, train.json and config.json
their `content_sha256` (alter.io); each is verified when read. A damaged resume state is refused
(`check_resume_state`, before the data is read) unless `restart_changed`, which starts the run over.
"""

import copy
import csv
import io
import math
import os
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from alter.checkpoints import FINAL_WEIGHTS, save_weights
from alter.devices import set_precision, training_autocast, uses_autocast
from alter.errors import AlterError
from alter.integrity import nested_sha256
from alter.io import atomic_path, read_json, write_json_atomic, write_text_atomic
from alter.logs import LOG
from alter.logs import progress as progress_bar
from alter.models.config import TrainConfig
from alter.provenance import config_hash, package_versions

LossFn = Callable[[nn.Module, dict[str, Tensor], torch.Generator], Tensor]
LOSS_COLUMNS = ("step", "loss", "grad_norm", "samples_per_s", "elapsed_s")
STATE_FILE = "train_state.pt"
STATE_CHECKSUM = "sha256"  # train_state.pt key: nested_sha256 of the rest of the state
STATE_KEYS = ("step", "run_hash", "model", "ema", "optimizer", "torch_rng")


def checkpoint_name(step: int) -> str:
    return f"ema_{step:07d}.safetensors"


# --- EMA -----------------------------------------------------------------------------------------


@torch.no_grad()
def update_ema(ema: nn.Module, model: nn.Module, decay: float) -> None:
    """theta_ema <- decay theta_ema + (1 - decay) theta; buffers are copied."""
    ema_params = [p for p in ema.parameters()]
    params = [p.detach() for p in model.parameters()]
    torch._foreach_lerp_(ema_params, params, 1.0 - decay)
    for ema_buffer, buffer in zip(ema.buffers(), model.buffers(), strict=True):
        ema_buffer.copy_(buffer)


def ema_decay_at(step: int, config: TrainConfig) -> float:
    """decay, or with warm-up min(decay, (1 + n) / (10 + n)) after n updates."""
    if not config.ema_warmup:
        return config.ema_decay
    return min(config.ema_decay, (1 + step) / (10 + step))


# --- the loop ------------------------------------------------------------------------------------


def lr_at(step: int, config: TrainConfig) -> float:
    """Learning rate of optimiser step `step` (0-based): linear warm-up over train.warmup_steps, then
    constant (the paper) or a cosine from train.lr down to 0 at train.steps."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    if config.lr_schedule == "constant":
        return config.lr
    span = max(config.steps - config.warmup_steps, 1)
    progress = min((step - config.warmup_steps) / span, 1.0)
    return config.lr * 0.5 * (1.0 + math.cos(math.pi * progress))


def step_generator(seed: int, step: int) -> torch.Generator:
    """The torch.Generator of one training step: a pure function of (seed, step)."""
    state = np.random.SeedSequence([seed, step]).generate_state(2, dtype=np.uint32)
    return torch.Generator().manual_seed(int(state[0]) << 32 | int(state[1]))


def to_tensors(batch: dict[str, Any], device: torch.device | str = "cpu") -> dict[str, Tensor]:
    return {k: (torch.from_numpy(v) if isinstance(v, np.ndarray) else v).to(device) for k, v in batch.items()}


def pinned_batch(batch: dict[str, Any]) -> dict[str, Tensor]:
    """A batch as tensors in page-locked host memory, so that its copy to a GPU can overlap compute
    (`.to(device, non_blocking=True)`). CUDA only: a CPU-only torch cannot pin memory."""
    return {
        k: (torch.from_numpy(v) if isinstance(v, np.ndarray) else v).pin_memory() for k, v in batch.items()
    }


def device_batch(batch: dict[str, Any], device: torch.device) -> dict[str, Tensor]:
    """The batch on the training device: on the CPU as `to_tensors` always made it; on a GPU from the
    pinned copy that the prefetch thread made (`pinned_batch`), without blocking the host."""
    if device.type != "cuda":
        return to_tensors(batch, device)
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@dataclass
class TrainResult:
    step: int
    ema: nn.Module
    final_loss: float  # mean loss of the last loss.csv window
    samples_per_s: float
    resumed_from: int
    data_wait_s: float = 0.0  # time the loop spent blocked on the next batch (prefetch not ready)
    wall_time_s: float = 0.0


def _read_loss_rows(path: Path, up_to: int) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with path.open() as handle:
        return [row for row in csv.DictReader(handle) if int(float(row["step"])) <= up_to]


def _write_loss_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=LOSS_COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(path, buffer.getvalue())


def _save_state(path: Path, step: int, model, ema, optimizer, run_hash: str) -> None:
    state = {
        "step": step,
        "run_hash": run_hash,
        "model": model.state_dict(),
        "ema": ema.state_dict(),
        "optimizer": optimizer.state_dict(),
        "torch_rng": torch.get_rng_state(),
    }
    state[STATE_CHECKSUM] = nested_sha256(state)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


class DamagedRun(AlterError):
    """A file of a run folder that a resume reads is damaged (the message names it and what is wrong)."""


def read_state(path: str | os.PathLike, device: str | torch.device = "cpu") -> dict[str, Any]:
    """The resume state written by `train`, its checksum and layout verified; DamagedRun if not."""
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as error:  # torch.load's parsers raise many types on a damaged file
        detail = str(error).splitlines()[0] if str(error) else error.__class__.__name__
        raise DamagedRun(f"{path}: unreadable resume state ({detail[:200]})") from None
    if not isinstance(state, dict) or STATE_CHECKSUM not in state:
        raise DamagedRun(
            f"{path}: resume state without its {STATE_CHECKSUM} (damaged, or written by an older alter)"
        )
    stored = state.pop(STATE_CHECKSUM)
    try:
        matches = stored == nested_sha256(state)
    except TypeError:
        matches = False
    if not matches:
        raise DamagedRun(f"{path}: resume state does not match its {STATE_CHECKSUM}: the file is damaged")
    missing = [key for key in STATE_KEYS if key not in state]
    step = state.get("step")
    if missing or not isinstance(step, int) or isinstance(step, bool) or step < 0:
        raise DamagedRun(
            f"{path}: resume state lacks {missing or 'a valid step'} (not written by alter.train)"
        )
    return state


def _read_loss_log(path: Path, up_to: int) -> list[dict[str, float]]:
    """The loss log's rows up to step `up_to`, every value a number; DamagedRun if not."""
    try:
        rows = _read_loss_rows(path, up_to)
        for row in rows:
            for column in LOSS_COLUMNS:
                float(row[column])  # a garbled value raises ValueError, a missing column KeyError
        return rows
    except (KeyError, ValueError, TypeError, csv.Error, UnicodeDecodeError) as error:
        raise DamagedRun(f"{path}: unreadable loss log ({error.__class__.__name__}: {error})") from None


def _resume_problem(
    out: Path, device: str | torch.device = "cpu"
) -> tuple[dict[str, Any] | None, str | None]:
    """(resume state or None, why the run folder cannot be resumed from as it is, or None)."""
    state_path = out / STATE_FILE
    try:
        state = read_state(state_path, device) if state_path.exists() else None
        _read_loss_log(out / "loss.csv", state["step"] if state else 0)
        if state is not None and (out / "train.json").exists():
            read_json(out / "train.json")
    except AlterError as error:
        return None, str(error)
    return state, None


def _other_run(state: dict[str, Any] | None, out: Path, run_hash: str, steps: int) -> str | None:
    """Why a sound run folder holds another run's files (config, seed or data, or more steps), or None."""
    state_path = out / STATE_FILE
    if state is not None and state["run_hash"] != run_hash:
        return f"{state_path}: left by a run with a different config, seed or data"
    if state is not None and int(state["step"]) > steps:
        return f"{state_path}: already at step {int(state['step'])} > train.steps = {steps}"
    if state is None and any((out / "checkpoints").iterdir()):
        return f"{out / 'checkpoints'}: checkpoints without a resume state (another run's)"
    return None


def _refusal(problem: str, out: Path) -> str:
    return f"{problem}; delete {out}, choose another output folder, or pass --restart-changed to start over"


def check_resume_state(out_dir: str | os.PathLike, restart_changed: bool = False) -> None:
    """Refuse, before any work is done, a run folder whose resume state or log is damaged, unless
    `restart_changed` (then `train` deletes that run and starts over)."""
    out = Path(out_dir)
    if restart_changed or not out.is_dir():
        return
    _, problem = _resume_problem(out)
    if problem:
        raise AlterError(_refusal(problem, out))


def clear_run(out: Path) -> None:
    """Delete what `train` writes into a run folder (resume state, checkpoints, log, summary, weights)."""
    for name in (STATE_FILE, "loss.csv", "train.json", FINAL_WEIGHTS, "config.json"):
        (out / name).unlink(missing_ok=True)
    for file in (out / "checkpoints").glob("*"):
        if file.is_file():
            file.unlink()


def _run_hash(config: TrainConfig, checkpoint_config: dict[str, Any], seed: int) -> str:
    """The hash of what changes a run's numbers: a resume state of another hash is another run's."""
    # steps / log_every / checkpoint_every may change between a run and its resume
    # (a cosine schedule depends on steps, so then steps stays in)
    volatile = ("log_every", "checkpoint_every") + (("steps",) if config.lr_schedule == "constant" else ())
    math_config = {k: v for k, v in config.to_dict().items() if k not in volatile}
    return config_hash({"train": math_config, "checkpoint": checkpoint_config, "seed": seed})


def _set_trainable(model: nn.Module, trainable: Iterable[nn.Parameter] | None) -> list[nn.Parameter]:
    """The parameters AdamW updates (default: all with requires_grad); every other one is frozen."""
    trainable = (
        list(trainable) if trainable is not None else [p for p in model.parameters() if p.requires_grad]
    )
    trainable_ids = {id(p) for p in trainable}
    for p in model.parameters():
        p.requires_grad_(id(p) in trainable_ids)
    return trainable


def _finished_result(summary_path: Path, step: int, ema: nn.Module, resumed_from: int) -> TrainResult:
    """The TrainResult of a run that had already finished, from its train.json."""
    summary = read_json(summary_path)
    return TrainResult(
        step, ema, summary["final_loss"], summary["samples_per_s"], resumed_from,
        summary.get("data_wait_s", 0.0), summary.get("wall_time_s", 0.0),
    )  # fmt: skip


def _training_step(
    model: nn.Module,
    ema: nn.Module,
    optimizer: torch.optim.Optimizer,
    trainable: list[nn.Parameter],
    loss_fn: LossFn,
    batch: dict[str, Tensor],
    config: TrainConfig,
    seed: int,
    step: int,
    device: torch.device,
) -> tuple[Tensor, Tensor]:
    """One optimiser step (0-based `step`) on `batch`, gradients clipped, then the EMA update:
    (loss, gradient norm before clipping). On a CUDA device with train.amp = auto the forward pass and
    the loss run under bf16 autocast (alter.devices.training_autocast); on the CPU never."""
    with training_autocast(device, config.amp):
        loss = loss_fn(model, batch, step_generator(seed, step))
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(trainable, config.grad_clip)
    for group in optimizer.param_groups:
        group["lr"] = lr_at(step, config)
    optimizer.step()
    update_ema(ema, model, ema_decay_at(step, config))
    return loss, grad_norm


def _append_loss_row(
    rows: list[dict[str, float]],
    window: "_LossWindow",
    bar,
    step: int,
    batch_rows: int,
    start: float,
    description: str,
) -> float:
    """Close the loss window ending at `step` into a loss.csv row (an AlterError if its loss is not
    finite), show it on the progress bar; its mean loss."""
    row = window.row(step, batch_rows, start)
    loss_value = row["loss"]
    if not math.isfinite(loss_value):
        raise AlterError(f"{description}: loss is {loss_value} before step {step}; lower train.lr")
    rows.append(row)
    bar.set_postfix(loss=f"{loss_value:.4f}", refresh=False)
    return loss_value


def _save_ema(
    ema: nn.Module,
    path: Path,
    config_json: dict[str, Any],
    step: int,
    checkpoint_tensors: Callable[[nn.Module], dict[str, Tensor]] | None,
) -> None:
    """Write the EMA weights at `step` (all of them, or what `checkpoint_tensors` picks) to `path`."""
    save_weights(
        ema, path, {**config_json, "step": step}, checkpoint_tensors(ema) if checkpoint_tensors else None
    )


def _save_checkpoint(
    out: Path,
    step: int,
    rows: list[dict[str, float]],
    config_json: dict[str, Any],
    model: nn.Module,
    ema: nn.Module,
    optimizer: torch.optim.Optimizer,
    run_hash: str,
    checkpoint_tensors: Callable[[nn.Module], dict[str, Tensor]] | None,
) -> None:
    """The checkpoint of `step`: its EMA weights, the loss log so far and the resume state."""
    _save_ema(ema, out / "checkpoints" / checkpoint_name(step), config_json, step, checkpoint_tensors)
    # the log before the state: a kill between them leaves rows past the state, which a
    # resume drops and writes again (the other order would lose the rows of this window)
    _write_loss_rows(out / "loss.csv", rows)
    _save_state(out / STATE_FILE, step, model, ema, optimizer, run_hash)


def train(
    model: nn.Module,
    loss_fn: LossFn,
    sample_batch: Callable[[int], dict[str, Any]],
    config: TrainConfig,
    out_dir: str | os.PathLike,
    trainable: Iterable[nn.Parameter] | None = None,
    checkpoint_config: dict[str, Any] | None = None,
    seed: int = 0,
    threads: int | None = None,
    device: str | torch.device = "cpu",
    progress: bool = True,
    description: str = "train",
    checkpoint_tensors: Callable[[nn.Module], dict[str, Tensor]] | None = None,
    restart_changed: bool = False,
) -> TrainResult:
    """Train `model` in place for config.steps steps (resuming from out_dir if a run was killed).

    A resume state left by a run of another config, seed or data is an error, unless
    `restart_changed`: then that run's files are deleted and training starts over (what a workflow
    rule wants: it reruns a job because its inputs changed, and removes only its declared outputs).
    """
    if threads:
        torch.set_num_threads(threads)
    device = torch.device(device)
    set_precision(device, config.amp)  # TF32 on CUDA unless train.amp = fp32; nothing on the CPU
    out = Path(out_dir)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    checkpoint_config = dict(checkpoint_config or {})
    run_hash = _run_hash(config, checkpoint_config, seed)
    model.to(device)
    trainable = _set_trainable(model, trainable)
    optimizer = torch.optim.AdamW(trainable, lr=config.lr, weight_decay=config.weight_decay)
    ema = copy.deepcopy(model).requires_grad_(False)

    step = resumed_from = _resume(out, model, ema, optimizer, device, run_hash, config.steps, restart_changed)
    if step:
        LOG.info("%s: resuming %s at step %d of %d", description, out, step, config.steps)
    rows = _read_loss_log(out / "loss.csv", step)
    summary_path = out / "train.json"
    if step >= config.steps and (out / FINAL_WEIGHTS).exists() and summary_path.exists():
        return _finished_result(summary_path, step, ema, resumed_from)

    config_json = {**checkpoint_config, "train": config.to_dict(), "seed": seed}
    write_json_atomic(out / "config.json", config_json)
    model.train()
    start = time.perf_counter()
    window, total_samples = _LossWindow(start), 0
    data_wait = 0.0  # seconds blocked on the prefetched batch: the data-loading stall
    loss_value = float(rows[-1]["loss"]) if rows else math.nan
    bar = progress_bar(config.steps, description, "step", initial=step, disable=not progress)
    # on a GPU the prefetch thread also pins the batch, so its copy overlaps the step before it
    draw = (lambda k: pinned_batch(sample_batch(k))) if device.type == "cuda" else sample_batch
    with ThreadPoolExecutor(max_workers=1) as prefetch:
        upcoming = prefetch.submit(draw, step) if step < config.steps else None
        while step < config.steps:
            waited = time.perf_counter()
            batch = device_batch(upcoming.result(), device)
            data_wait += time.perf_counter() - waited
            upcoming = prefetch.submit(draw, step + 1) if step + 1 < config.steps else None
            loss, grad_norm = _training_step(
                model, ema, optimizer, trainable, loss_fn, batch, config, seed, step, device
            )
            step += 1
            batch_rows = len(next(iter(batch.values())))
            total_samples += batch_rows
            window.add(loss, grad_norm)
            bar.update(1)
            if step % config.log_every == 0 or step == config.steps:
                loss_value = _append_loss_row(rows, window, bar, step, batch_rows, start, description)
            if step % config.checkpoint_every == 0 or step == config.steps:
                _save_checkpoint(
                    out, step, rows, config_json, model, ema, optimizer, run_hash, checkpoint_tensors
                )
    bar.close()
    elapsed = time.perf_counter() - start
    samples_per_s = total_samples / elapsed if elapsed > 0 and total_samples else 0.0
    _save_ema(ema, out / FINAL_WEIGHTS, config_json, step, checkpoint_tensors)
    result = TrainResult(step, ema, loss_value, samples_per_s, resumed_from, data_wait, elapsed)
    _write_summary(summary_path, result, run_hash, model, trainable, _compute_record(device, config.amp))
    LOG.info("%s: %d steps in %.1f s, %.1f %% of it waiting for data", description, step - resumed_from,
             elapsed, 100.0 * data_wait / elapsed if elapsed > 0 else 0.0)  # fmt: skip
    return result


class _LossWindow:
    """Sums of the loss and the gradient norm over the steps since the last loss.csv row. They stay
    on the device (no host sync per step) until `row` reads them, every log_every steps."""

    def __init__(self, start: float):
        self.loss, self.norm, self.n, self.start = 0.0, 0.0, 0, start

    def add(self, loss: Tensor, grad_norm: Tensor) -> None:
        self.loss = self.loss + loss.detach()
        self.norm = self.norm + grad_norm.detach()
        self.n += 1

    def row(self, step: int, batch_rows: int, run_start: float) -> dict[str, float]:
        """The loss.csv row of the window ending at `step`; the next window starts now."""
        now = time.perf_counter()
        row = {
            "step": step,
            "loss": float(self.loss) / self.n,
            "grad_norm": float(self.norm) / self.n,
            "samples_per_s": self.n * batch_rows / max(now - self.start, 1e-9),
            "elapsed_s": now - run_start,
        }
        self.loss, self.norm, self.n, self.start = 0.0, 0.0, 0, now
        return row


def _resume(
    out: Path, model, ema, optimizer, device, run_hash: str, steps: int, restart_changed: bool
) -> int:
    """The step to go on from: that of out_dir's resume state (loaded into `model`, `ema`, `optimizer`
    and torch's RNG), else 0. A state of another run, or a damaged one, is an AlterError unless
    `restart_changed`, which deletes that run's files and starts over."""
    state, stale = _resume_problem(out, device)  # stale: why the folder's files cannot be resumed from
    stale = stale or _other_run(state, out, run_hash, steps)
    if stale and not restart_changed:
        raise AlterError(_refusal(stale, out))
    if stale:
        LOG.warning("%s; deleting that run's files and starting over", stale)
        clear_run(out)
        return 0
    if state is None:
        return 0
    # a state that does not fit may have been half loaded when that shows: keep the fresh weights
    fresh = (copy.deepcopy(model.state_dict()), copy.deepcopy(ema.state_dict())) if restart_changed else None
    try:
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"].cpu())
    except (RuntimeError, KeyError, ValueError, TypeError, AttributeError) as error:
        detail = str(error).splitlines()[0] if str(error) else error.__class__.__name__
        problem = f"{out / STATE_FILE}: does not fit this model ({detail[:200]})"
        if fresh is None:
            raise AlterError(_refusal(problem, out)) from None
        model.load_state_dict(fresh[0])
        ema.load_state_dict(fresh[1])
        LOG.warning("%s; deleting that run's files and starting over", problem)
        clear_run(out)
        return 0
    return int(state["step"])


def _compute_record(device: torch.device, amp: str) -> dict[str, Any]:
    """Where the run computed, for train.json: the device, the GPU's name, the precision of a step."""
    record: dict[str, Any] = {"device": str(device)}
    if device.type == "cuda":
        record["gpu"] = torch.cuda.get_device_name(device)
        record["autocast"] = "bf16" if uses_autocast(device, amp) else None
        record["tf32"] = amp != "fp32"
    return record


def _write_summary(
    path: Path, result: TrainResult, run_hash: str, model: nn.Module, trainable, compute: dict[str, Any]
) -> None:
    """train.json: what the finished run did and how fast (read back when a finished run is asked
    again), and where it computed (`compute`: _compute_record)."""
    elapsed, data_wait = result.wall_time_s, result.data_wait_s
    write_json_atomic(
        path,
        {
            "steps": result.step,
            "resumed_from": result.resumed_from,
            "final_loss": result.final_loss,
            "samples_per_s": result.samples_per_s,
            "wall_time_s": elapsed,
            "data_wait_s": data_wait,
            "compute_fraction": 1.0 - data_wait / elapsed if elapsed > 0 else None,
            "config_hash": run_hash,
            "versions": package_versions(),
            "trainable_parameters": sum(p.numel() for p in trainable),
            "total_parameters": sum(p.numel() for p in model.parameters()),
            **compute,
        },
    )
