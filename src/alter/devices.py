"""Where the policies compute: the device every command resolves, the GPU's fast paths, the GPU a
process renders on. torch is imported on first use (the CLI builds its options from DEVICES).

    device = resolve_device("auto")          # cuda when torch sees a GPU, else cpu
    set_precision(device, "auto")            # TF32 matmuls and convolutions, on CUDA only
    with training_autocast(device, "auto"):  # bf16 autocast on CUDA (if supported), nothing on CPU
        loss = loss_fn(...)

- `DEVICES`: the choices of every `--device` option (`alter pretrain`, `adapt`, `evaluate`, `select`,
  `distill`, `bench gpu-check`, `bench loader`; default auto for training and gpu-check, cpu for the
  simulation commands); the scale configs' `device` key holds one of them (workflow/config/*.yaml).
- `AMP_MODES`: train.amp, the precision of a CUDA training step: `auto` (TF32 matmuls, and the
  forward and loss under bf16 autocast where the GPU supports bf16), `tf32` (TF32, no autocast),
  `fp32` (neither: float32 throughout, as on the CPU). (Not `off`: YAML reads an unquoted off as false.)
- `egl_device_for_process`: MUJOCO_EGL_DEVICE_ID from the GPU a job was given (CUDA_VISIBLE_DEVICES).

On the CPU nothing here changes a computation: `set_precision` and `training_autocast` do nothing, so a
CPU run is bit-identical to one before this module existed. The CUDA branches are written for a GPU
but were not run here (no GPU in our sessions; README, "Scaling out").
"""

import argparse
import contextlib
import os
from collections.abc import MutableMapping
from typing import TYPE_CHECKING

from alter.errors import AlterError

if TYPE_CHECKING:
    import torch

DEVICES = ("auto", "cpu", "cuda")
AMP_MODES = ("auto", "tf32", "fp32")  # train.amp (alter.models.config.TrainConfig.amp), see above


def resolve_device(name: "str | torch.device") -> "torch.device":
    """`auto` -> cuda when torch.cuda.is_available(), else cpu; `cpu`, `cuda` or `cuda:N` as given.
    Asking for CUDA where there is none is an AlterError (one line, exit 2 at the CLI)."""
    import torch

    text = str(name)
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(text)
    except RuntimeError:
        raise AlterError(f"--device {text}: choose from {', '.join(DEVICES)}") from None
    if device.type not in ("cpu", "cuda"):
        raise AlterError(f"--device {text}: choose from {', '.join(DEVICES)}")
    if device.type == "cuda" and not torch.cuda.is_available():
        build = f"CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
        raise AlterError(
            f"--device {text}: CUDA is not available here (torch {torch.__version__}, {build}); "
            "pass --device cpu, or --device auto to use a GPU only where there is one"
        )
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise AlterError(f"--device {text}: this process sees {torch.cuda.device_count()} GPU(s)")
    return device


def device_choice(value: str) -> str:
    """argparse `type` of every --device option: the name as given, checked against DEVICES (and
    cuda:N); resolved later by resolve_device, where the command runs."""
    if value not in DEVICES and not (value.startswith("cuda:") and value[5:].isdigit()):
        raise argparse.ArgumentTypeError(f"choose from {', '.join(DEVICES)} (or cuda:N)")
    return value


def check_amp(amp: str) -> None:
    if amp not in AMP_MODES:
        raise AlterError(f"train.amp = {amp!r}: choose from {', '.join(AMP_MODES)}")


def set_precision(device: "torch.device", amp: str) -> None:
    """On CUDA, let float32 matmuls and cuDNN convolutions use TF32 tensor cores (about 10 bits of
    mantissa in the products, float32 accumulation) unless train.amp = fp32; on the CPU, nothing."""
    check_amp(amp)
    if device.type != "cuda":
        return
    import torch

    torch.backends.cuda.matmul.allow_tf32 = amp != "fp32"
    torch.backends.cudnn.allow_tf32 = amp != "fp32"


def uses_autocast(device: "torch.device", amp: str) -> bool:
    """Whether a training step on `device` runs under bf16 autocast: train.amp = auto on a CUDA device
    that supports bf16; never on the CPU."""
    check_amp(amp)
    if amp != "auto" or device.type != "cuda":
        return False
    import torch

    return torch.cuda.is_bf16_supported()


def training_autocast(device: "torch.device", amp: str) -> contextlib.AbstractContextManager:
    """The context the forward pass and loss of a training step run in: bf16 autocast where
    `uses_autocast`, else a no-op (the CPU path never enters autocast)."""
    if uses_autocast(device, amp):
        import torch

        return torch.autocast("cuda", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def egl_device_for_process(environ: MutableMapping[str, str] = os.environ) -> str | None:
    """With MUJOCO_GL=egl and a GPU assigned to this process (CUDA_VISIBLE_DEVICES' first entry, as
    SLURM and a `CUDA_VISIBLE_DEVICES=1 snakemake ...` give it), render on that GPU:
    MUJOCO_EGL_DEVICE_ID = that index, unless the caller set MUJOCO_EGL_DEVICE_ID already. Returns
    the value set, or None when nothing changed (no GPU assigned: EGL renders as before, on Mesa's
    llvmpipe on a CPU machine). EGL numbers devices as the driver lists them, which on NVIDIA
    machines follows the GPUs' order; robosuite requires the id to be one of CUDA_VISIBLE_DEVICES."""
    if environ.get("MUJOCO_GL") != "egl" or "MUJOCO_EGL_DEVICE_ID" in environ:
        return None
    first = environ.get("CUDA_VISIBLE_DEVICES", "").split(",")[0].strip()
    if not first.isdigit():  # unset, empty, "-1" (GPUs hidden) or UUIDs: leave EGL's own choice
        return None
    environ["MUJOCO_EGL_DEVICE_ID"] = first
    return first
