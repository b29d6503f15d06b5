"""The coordination head: Delta == 0 at initialisation, the adapted policy is the base bit for bit,
no zero-init deadlock, a frozen base, checkpoints that reference (or embed) the base."""

import numpy as np
import pytest
import torch

from alter.checkpoints import fresh_adapted_policy, load_diffusion_policy, load_policy, save_policy
from alter.errors import AlterError
from alter.methods import COLLAB, REPLAY, alter_loss
from alter.models import edm
from alter.models.config import EvalConfig, ModelConfig, TrainConfig
from alter.models.residual import CoordinationHead, HeadConfig
from alter.policy import AdaptedPolicy, DiffusionPolicy

# every observation pathway at once: image, state and proprio
MODEL = ModelConfig(
    obs_keys=("rgb", "state", "proprio"),
    image_size=32,
    resnet_width=16,
    state_dim=4,
    proprio_dim=2,
    state_tokens=2,
    d_model=32,
    depth=2,
    heads=2,
    ff_dim=64,
    horizon=5,
)
HEAD = HeadConfig(
    d_model=16,
    depth=2,
    heads=2,
    ff_dim=32,
    cnn_channels=(8, 8, 16, 16),
    cnn_grid=1,
    state_hidden=8,
    state_tokens=1,
    base_token_layers=2,
)


def observation(seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "rgb": rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
        "state": rng.normal(size=4).astype(np.float32),
        "proprio": rng.normal(size=2).astype(np.float32),
    }


@pytest.fixture
def base_dir(tmp_path):
    """A base policy with non-trivial weights (F != 0) and normalisers, saved like `alter pretrain`."""
    torch.manual_seed(0)
    base = DiffusionPolicy(MODEL, EvalConfig(steps=3))
    with torch.no_grad():
        for p in base.network.parameters():
            p.add_(0.05 * torch.randn_like(p))
    base.normalisers["actions"].mean.fill_(0.1)
    base.normalisers["actions"].std.fill_(0.3)
    save_policy(base, tmp_path / "base")
    return tmp_path / "base"


def perturbed(policy: AdaptedPolicy) -> AdaptedPolicy:
    with torch.no_grad():
        for p in policy.head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return policy


@pytest.mark.parametrize("zero_inputs", [False, True])
def test_the_head_is_exactly_zero_at_initialisation(base_dir, zero_inputs):
    torch.manual_seed(1)
    policy = fresh_adapted_policy(base_dir, HEAD.replace(zero_inputs=zero_inputs))
    final = policy.head.final.linear
    assert not final.weight.any() and not final.bias.any()  # the output pathway, always
    for layer in policy.head.input_pathways():  # the inputs: random unless zero_inputs
        assert layer.weight.any() != zero_inputs and not layer.bias.any()
    obs = policy.stack_observations([observation(i) for i in range(4)])
    context = policy.encode(obs)
    x, sigma = torch.randn(4, 5, 7) * 3, torch.tensor([0.002, 0.3, 1.0, 40.0])
    with torch.no_grad():
        d_base = policy.base_prediction(x, sigma, context)
        raw = policy.head.raw(x, sigma, d_base, context.head)
        adapted = policy.adapted_denoise(x, sigma, context)
    assert torch.count_nonzero(raw) == 0
    assert torch.equal(adapted, policy.denoiser(x, sigma, context.base))
    assert d_base.abs().max() > 0  # the base itself is not trivial


def test_adapted_policy_acts_like_its_base_bit_for_bit_at_step_0(base_dir, tmp_path):
    torch.manual_seed(2)
    base = load_diffusion_policy(base_dir)
    adapted = fresh_adapted_policy(base_dir, HEAD)
    observations = [observation(i) for i in range(3)]
    expected = base.act(observations, generator=11)
    assert np.array_equal(adapted.act(observations, generator=11), expected)
    save_policy(adapted, tmp_path / "referenced")
    save_policy(adapted, tmp_path / "embedded", embed_base=True)
    for folder in ("referenced", "embedded"):
        loaded = load_policy(tmp_path / folder)
        assert isinstance(loaded, AdaptedPolicy) and loaded.kind == "ALTER"
        assert np.array_equal(loaded.act(observations, generator=11), expected)
    assert not np.array_equal(perturbed(adapted).act(observations, generator=11), expected)


def test_lambda_c_out_squared_is_one_so_the_weighted_residual_penalty_is_F_squared():
    sigma = torch.logspace(-3, np.log10(50), 200, dtype=torch.float64)
    assert torch.allclose(edm.loss_weight(sigma) * edm.c_out(sigma) ** 2, torch.ones_like(sigma), rtol=1e-12)
    head = CoordinationHead(MODEL, HEAD)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(0.1 * torch.randn_like(p))
    base = DiffusionPolicy(MODEL)
    obs = base.stack_observations([observation(i) for i in range(6)])
    base_context = base.encode(obs)
    context = head.encode(base_context, obs)
    x, s = torch.randn(6, 5, 7), torch.tensor([0.001, 0.01, 0.1, 1.0, 10.0, 50.0])
    d_base = base.denoiser(x, s, base_context)
    raw = head.raw(x, s, d_base, context)
    delta = head.residual(x, s, d_base, context)
    weighted = edm.loss_weight(s).reshape(-1, 1, 1) * delta**2
    torch.testing.assert_close(weighted, raw**2, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("zero_inputs", [False, True])
def test_no_zero_init_deadlock_every_head_parameter_gets_gradient(base_dir, zero_inputs):
    """Zeros are chained (output layer -> adaLN gates [-> side-branch output -> side-branch inside with
    zero_inputs]), so gradient reaches one link further per step: every parameter has had some within
    4 steps."""
    torch.manual_seed(3)
    policy = fresh_adapted_policy(base_dir, HEAD.replace(zero_inputs=zero_inputs)).train()
    assert not policy.denoiser.training and policy.head.training
    rng = np.random.default_rng(0)
    batch = {
        "rgb": torch.from_numpy(rng.integers(0, 256, (16, 32, 32, 3), dtype=np.uint8)),
        "state": torch.randn(16, 4),
        "proprio": torch.randn(16, 2),
        "actions": torch.rand(16, 5, 7) * 2 - 1,
        "source": torch.tensor([COLLAB] * 8 + [REPLAY] * 8),
    }
    loss_fn = alter_loss(TrainConfig(random_crop=False), retention_weight=1.0)
    optimiser = torch.optim.AdamW(policy.head.parameters(), lr=1e-3)
    seen = {name: 0.0 for name, _ in policy.head.named_parameters()}
    for step in range(4):
        loss = loss_fn(policy, batch, torch.Generator().manual_seed(step))
        optimiser.zero_grad()
        loss.backward()
        for name, p in policy.head.named_parameters():
            seen[name] += float(p.grad.abs().sum()) if p.grad is not None else 0.0
        optimiser.step()
    dead = [name for name, total in seen.items() if total == 0.0]
    assert not dead, f"never received gradient: {dead}"
    assert all(p.grad is None for p in policy.denoiser.parameters())
    assert not any(p.requires_grad for p in policy.denoiser.parameters())


def test_a_referenced_base_must_exist_and_match_its_sha256(base_dir, tmp_path):
    adapted = fresh_adapted_policy(base_dir, HEAD)
    save_policy(adapted, tmp_path / "adapted")
    assert (
        adapted.base_reference["sha256"]
        and (tmp_path / "adapted" / "model.safetensors").stat().st_size
        < (base_dir / "model.safetensors").stat().st_size
    )
    other = DiffusionPolicy(MODEL)
    save_policy(other, base_dir)  # the base folder now holds different weights
    with pytest.raises(AlterError, match="sha256"):
        load_policy(tmp_path / "adapted")
    (base_dir / "model.safetensors").unlink()
    with pytest.raises(AlterError, match="cannot find its base policy"):
        load_policy(tmp_path / "adapted")


def test_guidance_is_refused_and_the_base_kind_is_checked(base_dir, tmp_path):
    adapted = fresh_adapted_policy(base_dir, HEAD)
    adapted.eval_config = EvalConfig(steps=2, guidance=1.5)
    with pytest.raises(AlterError, match="guidance"):
        adapted.act([observation(0)])
    save_policy(adapted, tmp_path / "adapted")
    with pytest.raises(AlterError, match="not a base policy"):
        fresh_adapted_policy(tmp_path / "adapted", HEAD)
    with pytest.raises(AlterError, match="base_token_layers"):
        CoordinationHead(MODEL, HEAD.replace(base_token_layers=3))


@pytest.mark.parametrize("cross_attention", [False, True])
def test_cached_cross_attention_keys_give_the_same_denoiser_bit_for_bit(tmp_path, cross_attention):
    """The sampler computes cross-attention keys/values once per observation (base and head): the
    denoiser's output is exactly what it is without the cache."""
    torch.manual_seed(4)
    model = MODEL.replace(cross_attention=cross_attention)
    base = DiffusionPolicy(model, EvalConfig(steps=3))
    with torch.no_grad():
        for p in base.network.parameters():
            p.add_(0.05 * torch.randn_like(p))
    save_policy(base, tmp_path / "base")
    policy = perturbed(fresh_adapted_policy(tmp_path / "base", HEAD))
    obs = policy.stack_observations([observation(i) for i in range(3)])
    x, sigma = torch.randn(3, 5, 7) * 3, torch.tensor([0.01, 1.0, 30.0])
    with torch.no_grad():
        context = policy.encode(obs)
        cached = policy.network.cache_keys_values(context.base)
        assert (cached.kv is not None) == cross_attention
        assert torch.equal(base.denoiser(x, sigma, cached), base.denoiser(x, sigma, context.base))
        head = policy.head.cache_keys_values(context.head)
        assert head.kv is not None and len(head.kv) == HEAD.depth
        d_base = policy.base_prediction(x, sigma, context)
        assert torch.equal(
            policy.head.residual(x, sigma, d_base, head), policy.head.residual(x, sigma, d_base, context.head)
        )
        assert torch.equal(policy.denoise_fn(context)(x, sigma), policy.adapted_denoise(x, sigma, context))
        # repeat / cat carry the cache along (classifier-free guidance stacks two contexts); a batch of
        # 6 rows may take another matmul kernel than one of 3 on some CPUs, so this one is to rounding
        both = type(cached).cat([cached, cached.repeat(1)])
        torch.testing.assert_close(
            base.denoiser(torch.cat([x, x]), torch.cat([sigma, sigma]), both)[:3],
            base.denoiser(x, sigma, cached),
            rtol=1e-5,
            atol=1e-5,
        )
