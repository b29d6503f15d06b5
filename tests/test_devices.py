"""alter.devices: one device choice for every command, the GPU's precision settings, the GPU a
process renders on; checkpoints that load on either device. No GPU here: the CUDA branches are
exercised with torch.cuda's queries patched, never with a real device."""

import contextlib
import json

import pytest
import torch

from alter import devices
from alter.benchmarks import synthetic_streams
from alter.checkpoints import load_policy, save_policy
from alter.cli import main
from alter.data.sampler import ChunkSampler
from alter.devices import (
    egl_device_for_process,
    resolve_device,
    set_precision,
    training_autocast,
    uses_autocast,
)
from alter.errors import AlterError
from alter.models.config import EvalConfig, ModelConfig, TrainConfig
from alter.pretrain import base_denoising_loss, build_policy
from alter.train import read_state, to_tensors, train

SMALL = ModelConfig(
    obs_keys=("rgb", "proprio"), image_size=32, resnet_width=16, proprio_dim=8, d_model=64, depth=1,
    heads=4, ff_dim=128, horizon=8,
)  # fmt: skip


def small_policy(model: ModelConfig = SMALL):
    """A fresh policy on synthetic streams, its zero-initialised layers (the DiT's output layer and
    adaLN gates, so that D = c_skip x at first) drawn at random: the network then shapes the loss."""
    torch.manual_seed(0)
    sampler = ChunkSampler(synthetic_streams(model, episodes=4, length=40), model.horizon)
    policy = build_policy(model, EvalConfig(sampler="euler", steps=2), sampler)
    with torch.no_grad():
        for p in policy.parameters():
            if p.requires_grad and not p.any():
                p.normal_(0, 0.1)
    return policy, sampler


def one_batch(sampler, rows: int = 64, seed: int = 0):
    return to_tensors(
        {k: v for k, v in sampler.sample(rows, seed=[seed]).items() if k not in ("stream", "t")}
    )


@pytest.fixture
def no_cuda(monkeypatch):
    """torch.cuda as a CPU-only build has it, and any attempt to initialise CUDA an error."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)

    def refuse(*args, **kwargs):
        raise AssertionError("CUDA was initialised")

    monkeypatch.setattr(torch.cuda, "_lazy_init", refuse)


def test_auto_is_cuda_where_there_is_a_gpu_else_cpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(AlterError, match="sees 1 GPU"):
        resolve_device("cuda:1")
    with pytest.raises(AlterError, match="choose from auto, cpu, cuda"):
        resolve_device("mps")


def test_cuda_without_a_gpu_is_one_line_with_the_fix(no_cuda, capsys, tmp_path):
    with pytest.raises(AlterError, match=r"--device cuda: CUDA is not available here .*pass --device cpu"):
        resolve_device("cuda")
    for command in (
        ["pretrain", "--data", "x.hdf5", "--out", str(tmp_path / "run")],
        ["adapt", "--method", "ALTER", "--base", "b", "--collab", "c.hdf5", "--budget", "2", "--out", str(tmp_path / "a")],
        ["evaluate", "--policy", "p", "--task", "place_return", "--episodes", "1", "--seed", "0", "--out", str(tmp_path / "e.json")],
        ["bench", "gpu-check", "--out", str(tmp_path / "gpu.json")],
        ["select", "--run", "r", "--episodes", "1", "--seed", "0", "--out", str(tmp_path / "s.json")],
        ["distill", "--policy", "p", "--task", "place_return", "--episodes", "1", "--seed", "0", "--out", str(tmp_path / "d.hdf5")],
    ):  # fmt: skip
        assert main([*command, "--device", "cuda"]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "CUDA is not available here" in err, err
        assert not (tmp_path / "run").exists()


def test_the_cpu_path_never_enters_autocast_nor_touches_tf32(no_cuda, tmp_path):
    before = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
    for amp in ("auto", "tf32", "fp32"):
        set_precision(torch.device("cpu"), amp)
        assert not uses_autocast(torch.device("cpu"), amp)
        assert isinstance(training_autocast(torch.device("cpu"), amp), contextlib.nullcontext)
    assert (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32) == before
    policy, sampler = small_policy(SMALL.replace(obs_keys=("proprio",)))
    inner, seen = base_denoising_loss(TrainConfig()), []

    def loss_fn(model, batch, generator):
        seen.append(torch.is_autocast_enabled("cpu") or torch.is_autocast_enabled("cuda"))
        return inner(model, batch, generator)

    config = TrainConfig(steps=2, batch_size=8, checkpoint_every=2, log_every=1)
    draw = lambda step: {k: v for k, v in sampler.sample(8, [0, step]).items() if k not in ("stream", "t")}  # noqa: E731
    train(policy, loss_fn, draw, config, tmp_path / "run", progress=False)
    assert seen == [False, False]
    summary = json.loads((tmp_path / "run" / "train.json").read_text())
    assert summary["device"] == "cpu" and "autocast" not in summary


def test_a_cuda_step_autocasts_to_bf16_unless_train_amp_says_otherwise(monkeypatch):
    """The CUDA branch of the choice (no GPU here: torch.cuda's answer is patched)."""
    cuda = torch.device("cuda")
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: True)
    assert uses_autocast(cuda, "auto") and not uses_autocast(cuda, "tf32") and not uses_autocast(cuda, "fp32")
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: False)  # e.g. a V100: TF32 and fp32 only
    assert not uses_autocast(cuda, "auto")
    with pytest.raises(AlterError, match=r"train\.amp = 'off': choose from auto, tf32, fp32"):
        TrainConfig(amp="off")
    with pytest.raises(AlterError, match=r"train\.amp"):
        uses_autocast(cuda, "bf16")


def test_bf16_autocast_keeps_the_edm_loss_within_3e_3_of_fp32():
    """The EDM loss (paper eq. 2) of a small RGB + proprio policy on one batch of 64 rows, in float32 and
    under bf16 autocast (the CPU's autocast here; a CUDA step uses the same op lists for matmuls and
    convolutions). Measured: relative difference 9.1e-4 on this batch (at most 1.0e-3 over ten batches;
    bf16 keeps 8 bits of mantissa, eps 3.9e-3). Tolerance: 3e-3 relative, about 3x this batch's. The
    difference must not be 0: then autocast did not run."""
    policy, sampler = small_policy()
    batch, loss_fn = one_batch(sampler), base_denoising_loss(TrainConfig())
    with torch.no_grad():
        fp32 = float(loss_fn(policy, batch, torch.Generator().manual_seed(0)))
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf16 = float(loss_fn(policy, batch, torch.Generator().manual_seed(0)))
    relative = abs(bf16 - fp32) / fp32
    assert 0 < relative < 3e-3, relative


def test_a_checkpoint_loads_on_the_cpu_without_cuda(no_cuda, tmp_path):
    """safetensors tensors are read to the host and then moved (`policy.to(device)`), the resume state
    with map_location: nothing in loading needs CUDA, whichever device wrote the files."""
    policy, sampler = small_policy(SMALL.replace(obs_keys=("proprio",)))
    config = TrainConfig(steps=2, batch_size=8, checkpoint_every=2, log_every=1)
    draw = lambda step: {k: v for k, v in sampler.sample(8, [0, step]).items() if k not in ("stream", "t")}  # noqa: E731
    train(policy, base_denoising_loss(config), draw, config, tmp_path / "run", progress=False)
    save_policy(policy, tmp_path / "policy")
    loaded = load_policy(tmp_path / "policy", device="cpu")
    assert loaded.device == torch.device("cpu")
    assert all(
        torch.equal(a, b)
        for a, b in zip(policy.state_dict().values(), loaded.state_dict().values(), strict=True)
    )
    state = read_state(tmp_path / "run" / "train_state.pt", device="cpu")
    assert all(t.device.type == "cpu" for t in state["model"].values())


@pytest.mark.parametrize(
    ("environ", "expected"),
    [
        ({"MUJOCO_GL": "egl"}, None),  # no GPU assigned (this machine): EGL as before
        ({"MUJOCO_GL": "egl", "CUDA_VISIBLE_DEVICES": "2,3"}, "2"),  # the first GPU a job was given
        (
            {"MUJOCO_GL": "egl", "CUDA_VISIBLE_DEVICES": "1", "MUJOCO_EGL_DEVICE_ID": "0"},
            None,
        ),  # the caller's
        ({"MUJOCO_GL": "egl", "CUDA_VISIBLE_DEVICES": ""}, None),
        ({"MUJOCO_GL": "egl", "CUDA_VISIBLE_DEVICES": "-1"}, None),
        ({"MUJOCO_GL": "egl", "CUDA_VISIBLE_DEVICES": "GPU-5d2c"}, None),
        ({"MUJOCO_GL": "osmesa", "CUDA_VISIBLE_DEVICES": "0"}, None),
    ],
)
def test_egl_renders_on_the_gpu_a_process_was_given(environ, expected):
    env = dict(environ)
    assert egl_device_for_process(env) == expected
    if expected is not None:
        assert env["MUJOCO_EGL_DEVICE_ID"] == expected
    else:
        assert env.get("MUJOCO_EGL_DEVICE_ID") == environ.get("MUJOCO_EGL_DEVICE_ID")


def test_every_device_option_offers_the_same_choices():
    from test_cli import PAGES

    with_device = [name for name, parser in PAGES.items() if "--device" in parser.format_help()]
    expected = {"alter pretrain", "alter adapt", "alter evaluate", "alter select", "alter distill",
                "alter bench gpu-check", "alter bench loader"}  # fmt: skip
    assert expected <= set(with_device)
    for name in with_device:
        assert "auto|cpu|cuda" in PAGES[name].format_help(), name
    assert devices.DEVICES == ("auto", "cpu", "cuda")
