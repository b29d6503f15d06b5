"""The four methods differ only in trainable set, data streams and loss; the losses compose as the paper
says; batches split 1:1; budgets are nested prefixes; no sample holds the partner's observation."""

from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from test_sampler import write_demo_file

from alter.checkpoints import fresh_adapted_policy, load_diffusion_policy, load_policy, save_policy
from alter.data.sampler import ChunkSampler
from alter.diagnostics import COLLAB_PHASES, collab_phase, collab_phases
from alter.errors import AlterError
from alter.methods import (
    COLLAB,
    METHODS,
    REPLAY,
    AdaptConfig,
    adapt_section,
    adaptation_data,
    alter_loss_terms,
    batch_sampler,
    build_model,
    first_episodes,
    get_method,
    panels_section,
    replay_shares,
)
from alter.models import edm
from alter.models.config import EvalConfig, ModelConfig, TrainConfig
from alter.policy import AdaptedPolicy
from alter.pretrain import base_denoising_loss, build_policy, held_out_loss, training_inputs
from alter.train import to_tensors

ROOT = Path(__file__).parents[1]


TINY = ModelConfig(
    obs_keys=("state", "proprio"), state_dim=5, proprio_dim=3, d_model=32, depth=1, heads=2, ff_dim=64, horizon=4,
    state_tokens=2,
)  # fmt: skip
CONFIG = AdaptConfig(steps=4, collab_batch=12, replay_batch=12, checkpoint_every=2, log_every=1, size="XS")


@pytest.fixture
def files(tmp_path):
    """A two-arm file (episode ids 0-7), two single-arm replay files (ids 100+, 200+), a tiny base."""
    collab = write_demo_file(
        tmp_path / "collab.hdf5",
        "place_wipe",
        2,
        [(f"pad{i % 2}_side{i // 2 % 2}", 10 + i) for i in range(8)],
    )
    place = write_demo_file(
        tmp_path / "place.hdf5", "place_return", 1, [("forward_pad0", 9)] * 5, first_id=100
    )
    wipe = write_demo_file(
        tmp_path / "wipe.hdf5", "wipe_return", 1, [("side0", 11)] * 5, first_id=200, seed=1
    )
    torch.manual_seed(0)
    data = adaptation_data(METHODS["ALTER"], collab, 4, [place, wipe], TINY.obs_keys)
    base = build_policy(TINY, EvalConfig(steps=2), ChunkSampler(data.replay, TINY.horizon))
    with torch.no_grad():
        for p in base.network.parameters():
            p.add_(0.05 * torch.randn_like(p))
    save_policy(base, tmp_path / "base")
    return {"collab": collab, "replay": [place, wipe], "base": tmp_path / "base"}


def episode_ids(streams) -> set[int]:
    return {int(s.obs["state"][0, 0]) for s in streams}


def test_budgets_are_nested_prefixes_and_replay_holds_as_many_episodes(files):
    assert (
        replay_shares(20, 2) == [10, 10] and replay_shares(5, 2) == [3, 2] and replay_shares(1, 2) == [1, 0]
    )
    data = adaptation_data(METHODS["ALTER"], files["collab"], 5, files["replay"], TINY.obs_keys)
    assert episode_ids(data.collab) == {0, 1, 2, 3, 4} and len(data.collab) == 10  # two agent streams each
    assert episode_ids(data.replay) == {100, 101, 102, 200, 201}
    assert episode_ids(first_episodes(files["collab"], TINY.obs_keys, 3)) <= episode_ids(data.collab)
    with pytest.raises(AlterError, match="holds 8 episodes, the budget needs 9"):
        adaptation_data(METHODS["ALTER"], files["collab"], 9, files["replay"], TINY.obs_keys)
    with pytest.raises(AlterError, match="--replay"):
        adaptation_data(METHODS["FS"], files["collab"], 4, [], TINY.obs_keys)
    with pytest.raises(AlterError, match="single-agent"):
        adaptation_data(METHODS["ALTER"], files["replay"][0], 2, files["replay"], TINY.obs_keys)


def test_batches_split_1_to_1_and_ft_multi_never_sees_replay(files):
    for name, method in METHODS.items():
        data = adaptation_data(method, files["collab"], 4, files["replay"], TINY.obs_keys)
        batch = batch_sampler(method, data, TINY.horizon, CONFIG, seed=0)(3)
        ids = batch["state"][:, 0]
        if method.uses_replay:
            assert np.array_equal(batch["source"], [COLLAB] * 12 + [REPLAY] * 12)
            assert np.all(ids[:12] < 100) and np.all(ids[12:] >= 100)
        else:
            assert name == "FT-multi" and data.replay == [] and data.replay_files == []
            assert np.array_equal(batch["source"], [COLLAB] * 12) and np.all(ids < 100)
    paper = AdaptConfig(collab_batch=256, replay_batch=256)
    assert paper.train_config(TrainConfig(), METHODS["ALTER"]).batch_size == 512
    assert paper.train_config(TrainConfig(), METHODS["FT-multi"]).batch_size == 256


def test_adapt_lr_sets_each_named_methods_peak_rate_and_the_rest_keep_train_lr():
    base = TrainConfig(lr=0.001)
    config = AdaptConfig.from_dict({"lr": {"ALTER": 0.01, "FS": 0.003}}, "adapt")
    rates = {name: config.train_config(base, method).lr for name, method in METHODS.items()}
    assert rates == {"ALTER": 0.01, "FS": 0.003, "FT-mixed": 0.001, "FT-multi": 0.001, "ALTER-enc": 0.001}
    assert AdaptConfig().train_config(base, METHODS["ALTER"]).lr == 0.001
    with pytest.raises(AlterError, match=r"adapt\.lr names method 'BC'"):
        AdaptConfig.from_dict({"lr": {"BC": 0.01}}, "adapt")
    with pytest.raises(AlterError, match="lr"):  # the schema refuses a rate that is not positive
        adapt_section({"adapt": {"lr": {"ALTER": 0}}})


def test_pooled_two_arm_samples_never_hold_the_partners_observation(files):
    data = adaptation_data(METHODS["ALTER"], files["collab"], 8, files["replay"], TINY.obs_keys)
    batch = batch_sampler(METHODS["ALTER"], data, TINY.horizon, CONFIG.replace(collab_batch=4000), seed=1)(0)
    rows = batch["source"] == COLLAB
    code, actions = batch["state"][rows, :3], batch["actions"][rows, 0, :3]
    assert np.array_equal(code, actions)  # same episode, same agent, same timestep
    assert set(np.unique(code[:, 1])) == {0, 1}  # both agents pooled
    assert (code[:, 1] == 1).mean() == pytest.approx(0.5, abs=0.03)


def test_methods_differ_only_in_trainable_set_data_and_loss(files):
    assert {n: (m.start, m.trains, m.streams, m.loss) for n, m in METHODS.items()} == {
        "ALTER": ("base+head", "head", ("collab", "replay"), "alter"),
        "FS": ("fresh", "all", ("collab", "replay"), "denoising"),
        "FT-mixed": ("base", "all", ("collab", "replay"), "denoising"),
        "FT-multi": ("base", "all", ("collab",), "denoising"),
        "ALTER-enc": ("base+head", "head+encoding", ("collab", "replay"), "alter"),
    }
    assert [n for n, m in METHODS.items() if not m.in_paper] == ["ALTER-enc"]
    assert all(bool(m.variant_of) != m.in_paper for m in METHODS.values())  # each variant says what it is
    base = load_diffusion_policy(files["base"])
    base_state = base.state_dict()
    for name, method in METHODS.items():
        data = adaptation_data(method, files["collab"], 4, files["replay"], TINY.obs_keys)
        built = build_model(method, files["base"], "XS", data, seed=0)
        trainable = {id(p) for p in built.trainable}
        if name == "ALTER":
            assert isinstance(built.policy, AdaptedPolicy)
            assert trainable == {id(p) for p in built.policy.head.parameters()}
            assert not any(p.requires_grad for p in built.policy.denoiser.parameters())
            assert built.policy.frozen_encoding is None
        elif name == "ALTER-enc":  # ALTER with --tune-base-encoder --hold-base-on-replay
            assert isinstance(built.policy, AdaptedPolicy) and built.policy.tuned_base_encoder
            encoding = {id(p) for p in built.policy.denoiser.parameters() if p.requires_grad}
            assert encoding and trainable == {id(p) for p in built.policy.head.parameters()} | encoding
            assert len(encoding) < len(list(built.policy.denoiser.parameters()))  # the decoder stays frozen
            assert built.policy.frozen_encoding is not None and built.info["hold_base_on_replay"]
        else:
            assert trainable == {id(p) for p in built.policy.parameters()} and built.policy.kind == name
        if method.start in ("base", "base+head"):  # starts from the base's EMA weights
            state = built.policy.state_dict()
            assert all(torch.equal(state[k], v) for k, v in base_state.items())
        else:  # FS: a fresh network, wider than the base, matched to base + head
            assert built.policy.model_config.d_model >= TINY.d_model
            assert built.info["fs_match"]["target"] == sum(p.numel() for p in base.parameters()) + sum(
                p.numel() for p in fresh_adapted_policy(files["base"], _xs(base)).head.parameters()
            )
    with pytest.raises(AlterError, match="choose from"):
        get_method("FT")


def _xs(base):
    from alter.models.sizing import head_config

    return head_config(base.model_config, "XS")


def test_alter_loss_is_coordination_plus_weighted_replay_with_replay_equal_to_F_squared(files):
    data = adaptation_data(METHODS["ALTER"], files["collab"], 4, files["replay"], TINY.obs_keys)
    built = build_model(METHODS["ALTER"], files["base"], "XS", data, seed=0)
    policy = built.policy.train()
    with torch.no_grad():
        for p in policy.head.parameters():
            p.add_(0.1 * torch.randn_like(p))
    batch = to_tensors(batch_sampler(METHODS["ALTER"], data, TINY.horizon, CONFIG, seed=0)(0))
    config = TrainConfig()
    terms = {
        w: alter_loss_terms(policy, batch, config, w, torch.Generator().manual_seed(5))
        for w in (0.0, 0.5, 2.0)
    }
    for w, t in terms.items():
        torch.testing.assert_close(t["total"], t["coordination"] + w * t["replay"])
        torch.testing.assert_close(t["replay"], terms[0.0]["replay"])
    # the same draws by hand: replay term = mean ||F||^2 on replay rows, coordination = EDM loss of D_base + Delta
    generator = torch.Generator().manual_seed(5)
    obs, x = training_inputs(policy, batch, config, generator)
    sigma = edm.sample_training_sigma(len(x), generator, config.p_mean, config.p_std)
    noise = torch.randn(x.shape, generator=generator)
    replay = batch["source"] == REPLAY
    with torch.no_grad():
        context = policy.encode(obs)
        noised = x + sigma.reshape(-1, 1, 1) * noise
        raw = policy.head.raw(noised, sigma, policy.base_prediction(noised, sigma, context), context.head)
        weighted = (
            edm.loss_weight(sigma[replay]).reshape(-1, 1, 1)
            * (edm.c_out(sigma[replay]).reshape(-1, 1, 1) * raw[replay]) ** 2
        )
        coordination = edm.denoising_loss(
            lambda y, s: policy.adapted_denoise(y, s, _rows(context, ~replay)),
            x[~replay],
            sigma[~replay],
            noise[~replay],
        )
    torch.testing.assert_close(terms[0.0]["replay"], (raw[replay] ** 2).mean())
    torch.testing.assert_close(terms[0.0]["replay"], weighted.mean(), rtol=1e-4, atol=0)
    torch.testing.assert_close(terms[0.0]["coordination"], coordination, rtol=1e-5, atol=1e-6)


def test_held_out_loss_is_the_training_objective_on_fixed_draws(files):
    """One batch of held_out_loss is base_denoising_loss on the same rows and draws; an ALTER policy
    whose head is still zero scores exactly as its base; other seeds draw other rows."""
    data = adaptation_data(METHODS["ALTER"], files["collab"], 4, files["replay"], TINY.obs_keys)
    sampler = ChunkSampler(data.collab, TINY.horizon)
    base, config = load_policy(files["base"]), TrainConfig(p_mean=0.0)
    one = held_out_loss(base, sampler, config, batches=1, rows=8, seed=3)
    drawn = sampler.sample(8, [3, 0, 0])
    batch = {k: torch.as_tensor(v) for k, v in drawn.items() if k not in ("stream", "t")}
    generator = torch.Generator().manual_seed(int(np.random.SeedSequence([3, 1, 0]).generate_state(1)[0]))
    with torch.no_grad():
        expected = base_denoising_loss(config)(base, batch, generator)
    assert one["loss"] == pytest.approx(float(expected), rel=1e-5) and one["batch_std"] == 0.0
    three = held_out_loss(base, sampler, config, batches=3, rows=8, seed=3)
    assert three == held_out_loss(base, sampler, config, batches=3, rows=8, seed=3)
    assert three["loss"] != held_out_loss(base, sampler, config, batches=3, rows=8, seed=4)["loss"]
    adapted = build_model(METHODS["ALTER"], files["base"], "XS", data, seed=0).policy.train()
    assert held_out_loss(adapted, sampler, config, 3, 8, 3)["loss"] == pytest.approx(three["loss"], rel=1e-6)
    assert adapted.training  # the mode it came in with
    with torch.no_grad():
        for p in adapted.head.parameters():
            p.add_(0.1 * torch.randn_like(p))
    assert held_out_loss(adapted, sampler, config, 3, 8, 3)["loss"] != pytest.approx(three["loss"], rel=1e-5)


def test_bench_loss_per_agent_and_with_the_partner_hidden(tmp_path, capsys):
    import json

    from alter.cli import main
    from alter.envs.observations import PROPRIO_DIM, STATE_DIM

    modes = [(f"pad{i % 2}_side{i // 2 % 2}", 12) for i in range(4)]
    two_arm = write_demo_file(tmp_path / "two.hdf5", "place_wipe", 2, modes, STATE_DIM, PROPRIO_DIM)
    one_arm = write_demo_file(tmp_path / "one.hdf5", "place_return", 1, modes[:2], STATE_DIM, PROPRIO_DIM)
    model = TINY.replace(state_dim=STATE_DIM, proprio_dim=PROPRIO_DIM)
    data = adaptation_data(METHODS["ALTER"], two_arm, 2, [one_arm], model.obs_keys)
    torch.manual_seed(0)
    base = build_policy(model, EvalConfig(steps=2), ChunkSampler(data.replay, model.horizon))
    with torch.no_grad():  # off its zero-initialised output, so that the observation matters
        for p in base.network.parameters():
            p.add_(0.05 * torch.randn_like(p))
    save_policy(base, tmp_path / "base")
    out = tmp_path / "loss.json"
    args = [
        "bench",
        "loss",
        "--policies",
        str(tmp_path / "base"),
        "--episodes",
        "2",
        "--batches",
        "2",
        "--rows",
        "4",
    ]
    assert main([*args, "--data", str(two_arm), "--hide-partner-objects", "--out", str(out)]) == 0
    entry = json.loads(out.read_text())["policies"][str(tmp_path / "base")]
    assert sorted(entry) == ["full/agent0", "full/agent1", "partner_hidden/agent0", "partner_hidden/agent1"]
    assert entry["full/agent0"]["loss"] != entry["partner_hidden/agent0"]["loss"]  # the hidden fields matter
    capsys.readouterr()
    bad = tmp_path / "bad.json"
    assert main([*args, "--data", str(one_arm), "--hide-partner-objects", "--out", str(bad)]) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("[robosuite")]
    assert len(err) == 1 and "one.hdf5" in err[0] and "two-arm" in err[0] and not bad.exists()
    assert main([*args, "--data", str(one_arm), "--by-phase", "--out", str(bad)]) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("[robosuite")]
    assert len(err) == 1 and "one.hdf5" in err[0] and "two-arm" in err[0] and not bad.exists()

    # --by-phase: every row in one phase of its agent, the phases' row-weighted mean the whole loss
    phased = tmp_path / "phases.json"
    assert main([*args, "--data", str(two_arm), "--by-phase", "--out", str(phased)]) == 0
    by_phase = json.loads(phased.read_text())["policies"][str(tmp_path / "base")]
    for agent in (0, 1):
        result, plain = by_phase[f"full/agent{agent}"], entry[f"full/agent{agent}"]
        assert result["loss"] == plain["loss"]  # the same draws as without the split
        phases = result["phases"]
        assert set(phases) <= set(COLLAB_PHASES[agent])
        assert sum(p["rows"] for p in phases.values()) == 2 * 4
        mean = sum(p["loss"] * p["rows"] for p in phases.values()) / 8
        assert mean == pytest.approx(result["loss"], rel=1e-5)


def _two_arm_state(agent: int, wiped: int, target_return: bool = False, tray_off_pad: float = 0.3):
    from alter.envs import scene
    from alter.envs.observations import STATE_DIM, STATE_SLICES

    state = np.zeros(STATE_DIM)
    mask = np.ones(scene.N_TILES)
    mask[:wiped] = 0.0
    state[STATE_SLICES["dirt_mask"]] = mask
    state[STATE_SLICES["return_pad_target"]] = float(target_return)
    state[STATE_SLICES["tray_from_dest_pad0"]] = (tray_off_pad, 0.0, 0.0)
    state[STATE_SLICES["tray_from_dest_pad1"]] = (0.5, 0.2, 0.0)
    return state


def test_collab_phase_reads_the_hold_and_the_wipe_from_the_rows_own_state():
    from alter.envs import scene

    needed = int(np.ceil(scene.COVERAGE_SUCCESS * scene.N_TILES))  # tiles for the task's coverage
    assert collab_phase(0, _two_arm_state(0, 0)) == "to_pad"
    assert collab_phase(0, _two_arm_state(0, needed, target_return=False)) == "to_pad"
    parked = dict(target_return=True, tray_off_pad=0.005)
    assert collab_phase(0, _two_arm_state(0, needed - 1, **parked)) == "parked_dirty"
    assert collab_phase(0, _two_arm_state(0, needed, **parked)) == "parked_wiped"
    assert collab_phase(0, _two_arm_state(0, needed, target_return=True, tray_off_pad=0.05)) == "returning"
    assert collab_phase(1, _two_arm_state(1, 0)) == "before_wipe"
    assert collab_phase(1, _two_arm_state(1, 1)) == "wiping"
    assert collab_phase(1, _two_arm_state(1, needed - 1)) == "wiping"
    assert collab_phase(1, _two_arm_state(1, needed)) == "wiped"
    rows = np.stack([_two_arm_state(1, 0), _two_arm_state(1, needed)])
    assert collab_phases(1)(rows) == ["before_wipe", "wiped"]
    with pytest.raises(AlterError, match="agent 2"):
        collab_phase(2, _two_arm_state(0, 0))


def _rows(context, rows):
    from alter.models.dit import ObservationContext
    from alter.models.residual import HeadContext
    from alter.policy import AdaptedContext

    base = ObservationContext([t[rows] for t in context.base.tokens], [p[rows] for p in context.base.pooled])
    return AdaptedContext(base, HeadContext(context.head.tokens[rows], context.head.cond[rows]))


def test_adapt_schema_defaults_are_the_dataclass_defaults_and_panels_are_disjoint():
    schema = yaml.safe_load((ROOT / "workflow/schemas/adapt.schema.yaml").read_text())
    props = schema["$defs"]["adapt"]["properties"]
    for key, value in AdaptConfig().to_dict().items():
        assert props[key]["default"] == value, key
    assert schema["$defs"]["adapt"]["additionalProperties"] is False
    assert schema["$defs"]["panels"]["additionalProperties"] is False
    adapt, panels = adapt_section({}), panels_section({})
    assert adapt["budgets"] == [20, 40, 60] and adapt["sizes"] == ["L"]
    assert adapt["replay"]["episodes_per_task"] * 2 >= max(adapt["budgets"])
    with pytest.raises(AlterError, match="unknown key"):
        adapt_section({"adapt": {"lambda": 1.0}})
    from alter.panels import make_panel
    from alter.replay import replay_seed

    seeds = {}
    for name in ("selection", "coordination", "source"):
        panel = make_panel(200, panels[f"{name}_seed"], ["a", "b", "c", "d"])
        seeds[name] = {e["seed"] for e in panel}
    seeds["replay"] = {replay_seed(adapt["replay"]["seed"], k, a) for k in range(60) for a in range(20)}
    seeds["demos"] = {replay_seed(0, k, a) for k in range(600) for a in range(10)}  # alter demos --seed 0
    names = list(seeds)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert not seeds[a] & seeds[b], (a, b)
