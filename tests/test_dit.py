"""Encoders and the DiT trunk: the paper's parameter counts, zero init, decentralised rows."""

import pytest
import torch

from alter.errors import AlterError
from alter.models import edm
from alter.models.config import ModelConfig, get_scale
from alter.models.dit import DiT, parameter_breakdown
from alter.models.encoders import ResNet18GroupNorm, random_resized_crop

SMALL = ModelConfig(
    obs_keys=("rgb", "state", "proprio"),
    image_size=64,
    resnet_width=16,
    state_dim=5,
    proprio_dim=3,
    state_tokens=2,
    d_model=32,
    depth=2,
    heads=4,
    ff_dim=64,
    horizon=6,
)


def observation(config: ModelConfig, batch: int, seed: int = 0) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    size = config.image_size
    return {
        "rgb": torch.randint(0, 256, (batch, size, size, 3), generator=generator, dtype=torch.uint8),
        "state": torch.randn(batch, config.state_dim, generator=generator),
        "proprio": torch.randn(batch, config.proprio_dim, generator=generator),
    }


def test_resnet18_groupnorm_has_the_paper_count_and_16_tokens():
    encoder = ResNet18GroupNorm()
    assert sum(p.numel() for p in encoder.parameters()) == 11_176_512
    norms = [m for m in encoder.modules() if isinstance(m, torch.nn.GroupNorm)]
    assert norms and all(m.num_groups == m.num_channels // 16 for m in norms)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in encoder.modules())
    with torch.no_grad():
        tokens = encoder(torch.zeros(2, 3, 128, 128))
    assert tokens.shape == (2, 16, 512)


def test_paper_base_denoiser_has_exactly_17446215_parameters():
    counts = parameter_breakdown(DiT(get_scale("paper").model))
    assert counts["image_encoder"] == 11_176_512
    assert counts["total"] == 17_446_215
    assert counts["total"] - counts["image_encoder"] == 6_269_703


def test_cross_attention_adds_attention_and_three_more_modulations():
    d, depth = SMALL.d_model, SMALL.depth
    plain = parameter_breakdown(DiT(SMALL))["total"]
    crossed = parameter_breakdown(DiT(SMALL.replace(cross_attention=True)))["total"]
    assert crossed - plain == depth * ((4 * d * d + 4 * d) + 3 * (d * d + d))


def test_network_output_is_zero_at_initialisation():
    network = DiT(SMALL)
    denoiser = edm.Denoiser(network)
    x = torch.randn(3, SMALL.horizon, 7)
    sigma = torch.tensor([0.01, 1.0, 20.0])
    with torch.no_grad():
        context = network.encode(observation(SMALL, 3))
        assert torch.equal(network(x, edm.c_noise(sigma), context), torch.zeros_like(x))
        torch.testing.assert_close(denoiser(x, sigma, context), edm.c_skip(sigma).reshape(3, 1, 1) * x)


def trained_looking(config: ModelConfig, seed: int = 0) -> DiT:
    """A DiT with every parameter perturbed away from its (partly zero) initialisation."""
    torch.manual_seed(seed)
    network = DiT(config)
    with torch.no_grad():
        for p in network.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return network.eval()


def test_rows_are_independent_so_agents_never_see_each_other():
    """Changing one row's observation or noise leaves every other row's output bit-identical."""
    network = trained_looking(SMALL)
    obs = observation(SMALL, 4)
    x = torch.randn(4, SMALL.horizon, 7)
    c = torch.linspace(-1, 1, 4)
    with torch.no_grad():
        base = network(x, c, network.encode(obs))
        other = {k: v.clone() for k, v in obs.items()}
        for value in other.values():
            value[0] = value[1]
        x2 = x.clone()
        x2[0] += 1
        changed = network(x2, c, network.encode(other))
        alone = network(x[2:3], c[2:3], network.encode({k: v[2:3] for k, v in obs.items()}))
    assert not torch.allclose(base[0], changed[0])
    torch.testing.assert_close(base[1:], changed[1:], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(alone, base[2:3], rtol=1e-5, atol=1e-6)


def test_dropped_observation_removes_its_influence():
    network = trained_looking(SMALL)
    drop = torch.tensor([True, True])
    x, c = torch.randn(2, SMALL.horizon, 7), torch.zeros(2)
    with torch.no_grad():
        a = network(x, c, network.encode(observation(SMALL, 2, seed=1), drop))
        b = network(x, c, network.encode(observation(SMALL, 2, seed=2), drop))
    torch.testing.assert_close(a, b)


@pytest.mark.parametrize("keys", [("state",), ("proprio",), ("rgb",), ("state", "proprio")])
def test_each_observation_pathway_alone(keys):
    config = SMALL.replace(obs_keys=keys)
    network = trained_looking(config)
    obs = {k: v for k, v in observation(config, 2).items() if k in keys}
    with torch.no_grad():
        out = network(torch.randn(2, config.horizon, 7), torch.zeros(2), network.encode(obs))
    assert out.shape == (2, config.horizon, 7) and torch.isfinite(out).all()


def test_random_resized_crop_keeps_shape_and_is_identity_at_full_scale():
    images = torch.rand(3, 3, 16, 16)
    generator = torch.Generator().manual_seed(0)
    cropped = random_resized_crop(images, generator)
    assert cropped.shape == images.shape and not torch.allclose(cropped, images)
    same = random_resized_crop(images, generator, scale=(1.0, 1.0), ratio=(1.0, 1.0))
    torch.testing.assert_close(same, images, atol=1e-5, rtol=0)


def test_alter_params_prints_the_paper_count(capsys):
    import json

    from alter.cli import main

    assert main(["params", "--scale", "paper"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["base_total"] == 17_446_215 and report["breakdown"]["image_encoder"] == 11_176_512


def test_state_with_proprio_feeds_proprio_into_the_state_tokens():
    import dataclasses

    config = dataclasses.replace(SMALL, obs_keys=("state", "proprio"), state_with_proprio=True)
    plain = dataclasses.replace(config, state_with_proprio=False)
    fused_net, plain_net = DiT(config), DiT(plain)
    first = fused_net.observation.state_tokenizer.mlp[0]
    assert first.in_features == config.state_dim + config.proprio_dim
    assert plain_net.observation.state_tokenizer.mlp[0].in_features == config.state_dim
    obs = observation(config, 3)
    moved = dict(obs, proprio=obs["proprio"] + 1.0)
    tokenizer = fused_net.observation.state_tokenizer
    with torch.no_grad():
        a = tokenizer(torch.cat([obs["state"], obs["proprio"]], -1))
        b = (
            fused_net.observation(obs)[:, : config.state_tokens]
            - fused_net.observation.pos[: config.state_tokens]
        )
        c = fused_net.observation(moved)[:, : config.state_tokens]
    assert torch.allclose(a, b, atol=1e-6)
    assert not torch.allclose(b + fused_net.observation.pos[: config.state_tokens], c)


def test_objects_tokenizer_keeps_each_group_in_its_own_tokens():
    """With state_tokenizer = objects, each group's tokens read only that group's entries (and proprio):
    changing the other group moves the other tokens only."""
    import dataclasses

    from alter.models.encoders import GroupedStateTokenizer

    config = dataclasses.replace(
        SMALL, obs_keys=("state", "proprio"), state_with_proprio=True, state_tokenizer="objects",
        state_groups=((0, 1, 4), (2, 3)),
    )  # fmt: skip
    net = DiT(config)
    tokenizer = net.observation.state_tokenizer
    assert isinstance(tokenizer, GroupedStateTokenizer)
    assert [g.mlp[0].in_features for g in tokenizer.groups] == [3 + 3, 2 + 3]
    obs = observation(config, 3)
    moved = dict(obs, state=obs["state"].clone())
    moved["state"][:, 2:4] += 1.0  # the second group
    with torch.no_grad():
        a, b = net.observation(obs), net.observation(moved)
    assert a.shape == (3, config.state_tokens + 1, config.d_model)
    assert torch.equal(a[:, :1], b[:, :1]) and not torch.allclose(a[:, 1:2], b[:, 1:2])
    moved_proprio = dict(obs, proprio=obs["proprio"] + 1.0)
    with torch.no_grad():
        c = net.observation(moved_proprio)
    assert not torch.allclose(a[:, :1], c[:, :1]) and not torch.allclose(a[:, 1:2], c[:, 1:2])
    with pytest.raises(AlterError, match="not divisible by the 3 object groups"):
        dataclasses.replace(config, state_groups=((0,), (1,), (2, 3, 4)))
    with pytest.raises(AlterError, match=r"state_tokenizer = 'cnn': choose from mlp, objects"):
        dataclasses.replace(config, state_tokenizer="cnn")
    with pytest.raises(ValueError, match=r"needs model\.state_groups"):
        DiT(dataclasses.replace(config, state_groups=()))


def test_object_groups_cover_the_state_once():
    from alter.envs.observations import OBJECT_GROUPS, STATE_DIM, STATE_FIELDS, object_groups

    groups = object_groups()
    assert len(groups) == len(OBJECT_GROUPS) == 2
    assert sorted(i for g in groups for i in g) == list(range(STATE_DIM))
    assert {name for g in OBJECT_GROUPS for name in g} == {name for name, _ in STATE_FIELDS}
