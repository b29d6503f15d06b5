"""The training loop: a killed run resumes to the same weights; checkpoints reload bit-identically."""

import csv
import itertools
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml
from test_sampler import write_demo_file

from alter.checkpoints import load_diffusion_policy, load_weights
from alter.config import SCALES
from alter.errors import AlterError
from alter.models.config import EvalConfig, ModelConfig, Scale, TrainConfig, get_scale
from alter.pretrain import pretrain_base
from alter.train import lr_at, train

TINY = ModelConfig(
    obs_keys=("state", "proprio"), d_model=32, depth=1, heads=2, ff_dim=64, horizon=4, state_tokens=2
)
TINY_TRAIN = TrainConfig(steps=14, batch_size=16, checkpoint_every=6, log_every=2)
SAMPLING = EvalConfig(sampler="heun", steps=4)


@pytest.fixture
def demos(tmp_path):
    return write_demo_file(tmp_path / "demos.hdf5", episodes=[("m0", 30), ("m1", 25), ("m0", 20)])


def run(demos, out, model=TINY, train_config=TINY_TRAIN, seed=0):
    return pretrain_base([demos], out, model, train_config, SAMPLING, seed=seed, threads=1, progress=False)


def weights(path: Path) -> dict[str, torch.Tensor]:
    return load_weights(path)[0]


def test_a_killed_run_resumes_from_its_checkpoint_to_the_same_weights(demos, tmp_path, monkeypatch):
    whole = run(demos, tmp_path / "whole")
    assert whole.step == 14 and whole.resumed_from == 0
    summary = json.loads((tmp_path / "whole" / "train.json").read_text())
    assert 0.0 <= summary["data_wait_s"] <= summary["wall_time_s"]  # the data-loading stall, measured
    assert summary["device"] == "cpu" and "autocast" not in summary  # where it computed (alter.devices)
    assert summary["compute_fraction"] == pytest.approx(1.0 - summary["data_wait_s"] / summary["wall_time_s"])

    import alter.pretrain as pretrain_module

    real_loss = pretrain_module.base_denoising_loss

    def dying_loss(config):
        inner, calls = real_loss(config), [0]

        def loss_fn(model, batch, generator):
            calls[0] += 1
            if calls[0] == 9:  # killed between the checkpoints at steps 6 and 12
                raise KeyboardInterrupt
            return inner(model, batch, generator)

        return loss_fn

    monkeypatch.setattr(pretrain_module, "base_denoising_loss", dying_loss)
    with pytest.raises(KeyboardInterrupt):
        run(demos, tmp_path / "killed")
    killed = tmp_path / "killed"
    assert not (killed / "model.safetensors").exists()
    assert sorted(p.name for p in (killed / "checkpoints").iterdir()) == ["ema_0000006.safetensors"]
    monkeypatch.setattr(pretrain_module, "base_denoising_loss", real_loss)

    resumed = run(demos, killed)
    assert resumed.resumed_from == 6 and resumed.step == 14
    a, b = weights(tmp_path / "whole" / "model.safetensors"), weights(killed / "model.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    state_a = torch.load(tmp_path / "whole" / "train_state.pt", weights_only=True)
    state_b = torch.load(killed / "train_state.pt", weights_only=True)
    assert all(torch.equal(state_a["model"][k], state_b["model"][k]) for k in state_a["model"])
    with (killed / "loss.csv").open() as handle:
        steps = [int(row["step"]) for row in csv.DictReader(handle)]
    assert steps == [2, 4, 6, 8, 10, 12, 14]
    with (tmp_path / "whole" / "loss.csv").open() as h1, (killed / "loss.csv").open() as h2:
        assert [r["loss"] for r in csv.DictReader(h1)] == [r["loss"] for r in csv.DictReader(h2)]

    again = run(demos, killed)  # a finished run is not trained again
    assert again.step == 14 and again.resumed_from == 14


def test_resume_with_another_config_is_refused(demos, tmp_path):
    run(demos, tmp_path / "out", train_config=TINY_TRAIN.replace(steps=5))
    with pytest.raises(AlterError, match="different config, seed or data"):
        run(demos, tmp_path / "out", train_config=TINY_TRAIN.replace(steps=5), seed=1)
    with pytest.raises(AlterError, match=r"already at step 5 > train.steps = 3"):
        run(demos, tmp_path / "out", train_config=TINY_TRAIN.replace(steps=3))
    (tmp_path / "out" / "train_state.pt").unlink()
    with pytest.raises(AlterError, match="checkpoints without a resume state"):
        run(demos, tmp_path / "out", train_config=TINY_TRAIN.replace(steps=5))


@pytest.mark.parametrize("damage", ["truncated", "one byte flipped", "loss log garbled"])
def test_a_damaged_resume_state_is_refused_with_the_fix_or_restarted(demos, tmp_path, caplog, damage):
    out = tmp_path / "run"
    run(demos, out, train_config=TINY_TRAIN.replace(steps=8))  # stopped at step 8, as if killed there
    state = out / "train_state.pt"
    if damage == "truncated":
        state.write_bytes(state.read_bytes()[: state.stat().st_size // 2])
        problem = r"train_state\.pt: unreadable resume state"
    elif damage == "one byte flipped":  # in a tensor's bytes: torch.load reads it without complaint
        data = bytearray(state.read_bytes())
        data[len(data) // 2] ^= 0x40
        state.write_bytes(bytes(data))
        problem = r"train_state\.pt: (resume state does not match its sha256|unreadable resume state)"
    else:
        (out / "loss.csv").write_text("step,loss\n2,not-a-number\n")
        problem = r"loss\.csv: unreadable loss log"
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(AlterError, match=problem) as error:
        run(demos, out, train_config=TINY_TRAIN)
    assert "pass --restart-changed to start over" in str(error.value) and "\n" not in str(error.value)
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before  # nothing touched
    with caplog.at_level("WARNING", logger="alter"):
        result = pretrain_base([demos], out, TINY, TINY_TRAIN, SAMPLING, threads=1, progress=False,
                               restart_changed=True)  # fmt: skip
    assert "starting over" in caplog.text and result.resumed_from == 0 and result.step == 14
    reference = run(demos, tmp_path / "clean")
    a, b = weights(out / "model.safetensors"), weights(tmp_path / "clean" / "model.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a) and reference.step == 14


def test_a_resume_state_of_another_model_is_refused_or_restarted(demos, tmp_path, caplog):
    """A sound state whose tensors do not fit the model (written before the model's modules changed):
    refused with the fix; with --restart-changed the run starts over from fresh weights."""
    from alter.integrity import nested_sha256
    from alter.train import STATE_CHECKSUM

    out = tmp_path / "run"
    run(demos, out, train_config=TINY_TRAIN.replace(steps=8))
    path = out / "train_state.pt"
    state = torch.load(path, weights_only=True)
    state.pop(STATE_CHECKSUM)
    for part in ("model", "ema"):
        state[part]["frozen_copy.weight"] = torch.zeros(3)  # a module this model no longer has
    state[STATE_CHECKSUM] = nested_sha256(state)
    torch.save(state, path)
    with pytest.raises(AlterError, match=r"train_state\.pt: does not fit this model") as error:
        run(demos, out)
    assert "pass --restart-changed to start over" in str(error.value)
    with caplog.at_level("WARNING", logger="alter"):
        result = pretrain_base([demos], out, TINY, TINY_TRAIN, SAMPLING, threads=1, progress=False,
                               restart_changed=True)  # fmt: skip
    assert "starting over" in caplog.text and result.resumed_from == 0 and result.step == 14
    run(demos, tmp_path / "clean")
    a, b = weights(out / "model.safetensors"), weights(tmp_path / "clean" / "model.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)  # no half-loaded tensor stayed


def test_checkpoints_carry_a_checksum_of_their_tensors_and_config(demos, tmp_path):
    run(demos, tmp_path / "run")
    path = tmp_path / "run" / "model.safetensors"
    tensors, config = load_weights(path)
    data = bytearray(path.read_bytes())
    data[-3] ^= 0x01  # the last tensor's bytes: still a valid safetensors file
    path.write_bytes(bytes(data))
    with pytest.raises(
        AlterError, match=r"model\.safetensors: tensors or config do not match its content_sha256"
    ):
        load_weights(path)
    from safetensors.torch import save_file

    save_file(
        tensors, str(path), metadata={"config": json.dumps(config)}
    )  # no checksum: an older alter's file
    with pytest.raises(AlterError, match=r"no content_sha256 in its metadata \(written by an older alter\)"):
        load_weights(path)


def test_restart_changed_trains_anew_on_changed_data(tmp_path, caplog):
    """What a rerun of the workflow does after its demos changed: the old run's resume state and
    checkpoints go, and the result equals a run in an empty folder."""
    old = write_demo_file(tmp_path / "old.hdf5", episodes=[("m0", 30), ("m1", 25)])
    new = write_demo_file(tmp_path / "new.hdf5", episodes=[("m0", 22), ("m1", 28), ("m0", 26)])
    out, clean = tmp_path / "run", tmp_path / "clean"
    longer = TINY_TRAIN.replace(steps=18)  # its checkpoint at step 18 must not outlive it
    pretrain_base([old], out, TINY, longer, SAMPLING, threads=1, progress=False)
    assert (out / "checkpoints" / "ema_0000018.safetensors").exists()
    import shutil

    shutil.copy(new, old)  # same path, new content: the run hash follows the data
    with pytest.raises(AlterError, match="different config, seed or data"):
        run(old, out)
    with caplog.at_level("WARNING", logger="alter"):
        result = pretrain_base([old], out, TINY, TINY_TRAIN, SAMPLING, threads=1, progress=False,
                               restart_changed=True)  # fmt: skip
    assert "starting over" in caplog.text and result.resumed_from == 0 and result.step == 14
    reference = run(old, clean)
    assert (
        sorted(p.name for p in (out / "checkpoints").iterdir())
        == sorted(p.name for p in (clean / "checkpoints").iterdir())
        == ["ema_0000006.safetensors", "ema_0000012.safetensors", "ema_0000014.safetensors"]
    )
    a, b = weights(out / "model.safetensors"), weights(clean / "model.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a) and result.final_loss == reference.final_loss
    again = pretrain_base([old], out, TINY, TINY_TRAIN, SAMPLING, threads=1, progress=False,
                          restart_changed=True)  # fmt: skip
    assert again.resumed_from == 14  # an unchanged run is still resumed, not redone


def test_checkpoint_reloads_to_bit_identical_actions(demos, tmp_path):
    result = run(demos, tmp_path / "out")
    obs = [{"state": np.full(5, 0.3, np.float32), "proprio": np.zeros(3, np.float32)} for _ in range(3)]
    in_memory = result.ema.act(obs, generator=torch.Generator().manual_seed(7))
    loaded = load_diffusion_policy(tmp_path / "out")
    from_disk = loaded.act(obs, generator=torch.Generator().manual_seed(7))
    assert from_disk.shape == (3, 4, 7) and np.array_equal(in_memory, from_disk)
    assert np.array_equal(from_disk, load_diffusion_policy(tmp_path / "out").act(obs, 7))
    assert not np.array_equal(from_disk, loaded.act(obs, 8))
    # every EMA checkpoint is self-contained: safetensors + its config in the metadata
    ckpt = load_diffusion_policy(tmp_path / "out" / "checkpoints" / "ema_0000012.safetensors")
    assert ckpt.model_config == loaded.model_config
    config = json.loads((tmp_path / "out" / "config.json").read_text())
    assert config["model"]["state_dim"] == 5 and config["model"]["proprio_dim"] == 3
    # normaliser statistics live in the state dict
    state = weights(tmp_path / "out" / "model.safetensors")
    assert {"normalisers.actions.mean", "normalisers.state.std", "normalisers.proprio.mean"} <= set(state)


def test_range_obs_norm_is_fitted_recorded_and_reloaded(demos, tmp_path):
    result = run(demos, tmp_path / "out", model=TINY.replace(obs_norm="range"))
    loaded = load_diffusion_policy(tmp_path / "out")
    assert loaded.model_config.obs_norm == "range"
    config = json.loads((tmp_path / "out" / "config.json").read_text())
    assert config["model"]["obs_norm"] == "range"
    zscored = run(demos, tmp_path / "zscore")
    with h5py.File(demos) as f:
        states = np.concatenate([f[f"data/{k}/obs/agent0_state"][()] for k in f["data"]])
    z = loaded.normalisers["state"].normalise(torch.from_numpy(states)).numpy()
    assert np.abs(z).max() == pytest.approx(1, abs=1e-5)  # every training row within [-1, 1]
    assert not torch.equal(zscored.ema.normalisers["state"].std, loaded.normalisers["state"].std)
    # actions keep their z-score either way
    assert torch.equal(zscored.ema.normalisers["actions"].std, loaded.normalisers["actions"].std)
    obs = [{"state": np.full(5, 0.3, np.float32), "proprio": np.zeros(3, np.float32)}]
    assert np.array_equal(result.ema.act(obs, 7), loaded.act(obs, 7))
    with pytest.raises(AlterError, match=r"model.obs_norm = 'minmax': choose from zscore, range"):
        TINY.replace(obs_norm="minmax")


def test_rgb_pathway_trains_and_acts(tmp_path):
    demos = write_demo_file(tmp_path / "rgb.hdf5", episodes=[("m0", 10), ("m1", 12)], image_size=32)
    model = get_scale("smoke").model.replace(horizon=4)
    result = run(demos, tmp_path / "out", model=model, train_config=TINY_TRAIN.replace(steps=3, batch_size=4))
    policy = load_diffusion_policy(tmp_path / "out")
    obs = {
        "state": np.zeros(5, np.float32),
        "proprio": np.zeros(3, np.float32),
        "rgb": np.zeros((32, 32, 3), np.uint8),
    }
    chunk = policy.act([obs, obs], generator=0)
    assert chunk.shape == (2, 4, 7) and np.all(np.abs(chunk) <= 1) and np.isfinite(result.final_loss)


def test_frozen_parameters_stay_frozen(demos, tmp_path):
    from alter.data.sampler import ChunkSampler, read_streams
    from alter.pretrain import base_denoising_loss, build_policy

    sampler = ChunkSampler(read_streams([demos], TINY.obs_keys), TINY.horizon)
    policy = build_policy(TINY, SAMPLING, sampler, {"state_dim": 5, "proprio_dim": 3})
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    trainable = [*policy.network.decoder.parameters(), *policy.network.final.parameters()]
    config = TINY_TRAIN.replace(steps=3)
    train(policy, base_denoising_loss(config), lambda step: sampler.sample(8, [0, step]) | {}, config,
          tmp_path / "head", trainable=trainable, threads=1, progress=False)  # fmt: skip
    after = policy.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert any(k.startswith("denoiser.network.decoder.") for k in changed)
    assert all(k.startswith(("denoiser.network.decoder.", "denoiser.network.final.")) for k in changed)


def test_schema_defaults_are_the_dataclass_defaults():
    schema = yaml.safe_load((Path(__file__).parents[1] / "workflow/schemas/policy.schema.yaml").read_text())
    default = Scale().to_dict()
    for section in ("model", "train", "eval"):
        props = schema["$defs"][section]["properties"]
        assert set(props) == set(default[section]), section
        assert schema["$defs"][section]["additionalProperties"] is False
        for key, value in default[section].items():
            assert props[key]["default"] == value, f"{section}.{key}"


def test_every_scale_validates_against_the_schema():
    import jsonschema

    schema = yaml.safe_load((Path(__file__).parents[1] / "workflow/schemas/policy.schema.yaml").read_text())
    for scale in map(get_scale, SCALES):
        for section, values in scale.to_dict().items():
            jsonschema.validate(values, schema["$defs"][section])
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"d_model": 128, "bogus": 1}, schema["$defs"]["model"])
    with pytest.raises(AlterError, match="unknown key bogus"):
        ModelConfig.from_dict({"d_model": 128, "bogus": 1})


def test_alter_pretrain_cli_trains_the_smoke_scale_with_images(tmp_path, capsys):
    from alter.cli import main

    demos = write_demo_file(tmp_path / "rgb.hdf5", episodes=[("m0", 10), ("m1", 12)], image_size=32)
    out = tmp_path / "base"
    argv = [
        "pretrain",
        "--data",
        str(demos),
        "--out",
        str(out),
        "--scale",
        "smoke",
        "--steps",
        "4",
        "--threads",
        "1",
        "--override",
        "train.weight_decay=0.001",
    ]
    assert main(argv) == 0
    assert "pretrained" in capsys.readouterr().out
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["weight_decay"] == 0.001 and config["overrides"] == ["train.weight_decay=0.001"]
    assert (
        config["scale"] == "smoke"
        and config["train"]["steps"] == 4
        and config["model"]["obs_keys"][0] == "rgb"
    )
    assert load_diffusion_policy(out).model_config.image_size == 32
    assert (
        main(["pretrain", "--data", str(tmp_path / "none.hdf5"), "--out", str(out), "--scale", "smoke"]) == 2
    )


def test_lr_schedules():
    constant = TrainConfig(steps=100, lr=1e-3)
    assert all(lr_at(s, constant) == 1e-3 for s in (0, 50, 99))
    cosine = TrainConfig(steps=100, lr=1e-3, lr_schedule="cosine", warmup_steps=10)
    assert lr_at(0, cosine) == pytest.approx(1e-4) and lr_at(9, cosine) == pytest.approx(1e-3)
    assert lr_at(10, cosine) == pytest.approx(1e-3)
    assert lr_at(55, cosine) == pytest.approx(5e-4)
    assert lr_at(99, cosine) < 1e-6 and lr_at(100, cosine) == pytest.approx(0.0, abs=1e-12)
    values = [lr_at(s, cosine) for s in range(10, 100)]
    assert all(a >= b for a, b in itertools.pairwise(values))
    with pytest.raises(AlterError, match="lr_schedule"):
        TrainConfig(lr_schedule="linear")


def test_objects_tokenizer_gets_the_state_layouts_groups_and_reloads(tmp_path):
    """At pretraining the objects tokeniser's groups are filled from alter.envs' layout, recorded in the
    checkpoint's config and reloaded with it; data of another layout is one clear error."""
    from alter.envs.observations import STATE_DIM, object_groups
    from alter.models.config import EvalConfig
    from alter.pretrain import build_policy

    model = TINY.replace(state_tokenizer="objects", state_groups=())
    with pytest.raises(AlterError, match=f"needs the {STATE_DIM}-D state layout"):
        build_policy(model, EvalConfig(), None, {"state_dim": 5, "proprio_dim": 3})
    demos = write_demo_file(tmp_path / "d.hdf5", episodes=[("m0", 10), ("m1", 12)], state_dim=STATE_DIM)
    run(demos, tmp_path / "out", model=model)
    loaded = load_diffusion_policy(tmp_path / "out")
    assert loaded.model_config.state_groups == object_groups()
    config = json.loads((tmp_path / "out" / "config.json").read_text())
    assert config["model"]["state_tokenizer"] == "objects" and len(config["model"]["state_groups"]) == 2
