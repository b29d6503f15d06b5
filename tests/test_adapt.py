"""`alter distill`, `alter adapt`, `alter select`: replay files in the demo layout, the frozen base stays
bit-identical, every method's run loads with `load_policy`, selection picks the best (ties: later)."""

import json

import numpy as np
import pytest
import torch
from test_methods import TINY, files  # noqa: F401  (fixture)
from test_policy import FakeEnv, saved_policy

import alter.panels as panels
import alter.replay as replay
import alter.selection as selecting
from alter.checkpoints import (
    load_adapted_policy,
    load_diffusion_policy,
    load_policy,
    load_weights,
    save_policy,
)
from alter.cli import main
from alter.data.sampler import read_streams
from alter.data.store import list_demos, read_demo, validate
from alter.errors import AlterError
from alter.methods import AdaptConfig, adapt
from alter.models import edm
from alter.policy import AdaptedPolicy, DiffusionPolicy


class RecordingEnv(FakeEnv):
    """FakeEnv plus what the episode store records (flat state, metadata); success iff the seed is even."""

    def __init__(self, task, never_succeeds=False, **kwargs):
        super().__init__(task, **kwargs)
        self.task, self.robot, self.obs_keys = task, "Kinova3", ("state",)
        self.image_size, self.control_freq = 84, 20
        self.never_succeeds = never_succeeds

    def flat_state(self):
        return np.array([self.t, self.seed % 1000], np.float64)

    def success(self):
        return not self.never_succeeds and super().success()


def make_recording_env(task, **kwargs):
    return RecordingEnv(task, **kwargs)


class WideEnv(RecordingEnv):
    """RecordingEnv with the observation sizes of test_methods.TINY (state 5, proprio 3)."""

    @staticmethod
    def _widen(observations):
        return [{"state": np.append(o["state"], 0.0).astype(np.float32),
                 "proprio": np.append(o["proprio"], 0.0).astype(np.float32)} for o in observations]  # fmt: skip

    def reset(self, seed=None, mode=None):
        return self._widen(super().reset(seed, mode))

    def step(self, actions):
        observations, done, info = super().step(actions)
        return self._widen(observations), done, info


def make_wide_env(task, **kwargs):
    return WideEnv(task, **kwargs)


def make_hopeless_env(task, **kwargs):
    return RecordingEnv(task, never_succeeds=True, **kwargs)


def distill(tmp_path, name, episodes=4, **kwargs):
    return replay.distill_replay(
        saved_policy(tmp_path), "solo", episodes, 7, tmp_path / name, make_env=make_recording_env,
        progress=False, **kwargs,
    )  # fmt: skip


def test_distill_keeps_successful_rollouts_in_the_demo_layout(tmp_path):
    summary = distill(tmp_path, "replay.hdf5")
    meta = validate(tmp_path / "replay.hdf5")  # the store's own deep check
    assert meta["n_demos"] == 4 and meta["n_agents"] == 1 and meta["source"].startswith("policy-distilled")
    demos = [read_demo(tmp_path / "replay.hdf5", k) for k in range(4)]
    assert all(d["attrs"]["success"] and d["attrs"]["seed"] % 2 == 0 for d in demos)
    assert [d["attrs"]["mode"] for d in demos] == ["left", "right", "up", "left"]  # modes round robin
    assert all(d["attrs"]["length"] == 23 and d["actions"].shape == (23, 7) for d in demos)
    # obs[t] is what the policy saw before actions[t]: FakeEnv writes t into state[2]
    assert np.array_equal(demos[0]["obs"]["agent0_state"][:, 2], np.arange(23))
    assert summary["successes"] == 4 and summary["attempts"] >= 4
    assert (
        meta["success_rate"]
        == pytest.approx(4 / summary["attempts"])
        == pytest.approx(summary["success_rate"])
    )
    streams = read_streams([tmp_path / "replay.hdf5"], ["state", "proprio"])  # the training sampler reads it
    assert len(streams) == 4 and streams[0].actions.shape == (23, 7)


def test_distill_is_nested_keep_failed_and_parallel_agree(tmp_path):
    distill(tmp_path, "four.hdf5", 4)
    distill(tmp_path, "two.hdf5", 2)
    distill(tmp_path, "parallel.hdf5", 4, workers=2)
    for name in ("two.hdf5", "parallel.hdf5"):
        for k in range(len(list_demos(tmp_path / name))):
            a, b = read_demo(tmp_path / "four.hdf5", k), read_demo(tmp_path / name, k)
            assert a["attrs"]["seed"] == b["attrs"]["seed"] and np.array_equal(a["actions"], b["actions"])
    summary = distill(tmp_path, "all.hdf5", 5, keep_failed=True)
    assert summary["attempts"] == 5 and len(list_demos(tmp_path / "all.hdf5")) == 5
    kept = [read_demo(tmp_path / "all.hdf5", k)["attrs"] for k in range(5)]
    assert summary["successes"] == sum(a["success"] for a in kept) == sum(a["seed"] % 2 == 0 for a in kept)


def test_distill_gives_up_clearly_and_writes_nothing(tmp_path):
    with pytest.raises(AlterError, match=r"failed 3 rollouts in a row at replay slot 0 .*--keep-failed"):
        replay.distill_replay(
            saved_policy(tmp_path), "solo", 2, 7, tmp_path / "none.hdf5", max_attempts=3,
            make_env=make_hopeless_env, progress=False,
        )  # fmt: skip
    assert not (tmp_path / "none.hdf5").exists() and not list(tmp_path.glob(".none.hdf5*"))


def test_distill_fallback_keeps_the_last_failed_rollout_and_counts_it(tmp_path):
    summary = replay.distill_replay(
        saved_policy(tmp_path), "solo", 2, 7, tmp_path / "fallback.hdf5", max_attempts=3,
        fallback_failed=True, make_env=make_hopeless_env, progress=False,
    )  # fmt: skip
    assert summary["attempts"] == 6 and summary["successes"] == 0 and summary["kept_failed"] == 2
    kept = [read_demo(tmp_path / "fallback.hdf5", k)["attrs"] for k in range(2)]
    assert [a["seed"] for a in kept] == [replay.replay_seed(7, k, 2) for k in range(2)]  # the last attempt
    assert not any(a["success"] for a in kept)


def base_tensors(files):  # noqa: F811
    return load_weights(files["base"] / "model.safetensors")[0]


def test_adapt_runs_every_method_and_leaves_the_base_bit_identical(files, tmp_path):  # noqa: F811
    from alter.config import load_config

    replay_batch = load_config("smoke")["adapt"]["replay_batch"]
    before = base_tensors(files)
    replay = [str(f) for f in files["replay"]]
    for method in ("ALTER", "FS", "FT-mixed", "FT-multi", "ALTER-enc"):
        argv = ["adapt", "--method", method, "--base", str(files["base"]), "--collab", str(files["collab"]),
                "--budget", "4", "--replay", *replay, "--size", "XS", "--scale", "smoke",
                "--out", str(tmp_path / method), "--steps", "3", "--threads", "1"]  # fmt: skip
        assert main(argv) == 0
        policy = load_policy(tmp_path / method)
        config = json.loads((tmp_path / method / "config.json").read_text())
        assert policy.kind == config["kind"] == method
        assert config["adapt"]["budget"] == 4 and config["train"]["steps"] == 3
        uses_replay = method != "FT-multi"
        assert [r["episodes"] for r in config["data"]["replay"]] == ([2, 2] if uses_replay else [])
        assert config["adapt"]["replay_batch"] == (replay_batch if uses_replay else 0)
        assert np.isfinite(
            policy.act([{"state": np.zeros(5, np.float32), "proprio": np.zeros(3, np.float32)}], 0)
        ).all()
    trained = torch.load(tmp_path / "ALTER" / "train_state.pt", weights_only=True)  # the trained model itself
    for weights in (trained["model"], trained["ema"]):
        assert all(torch.equal(weights[k], v) for k, v in before.items())  # frozen base: bit-identical
        assert weights["head.final.linear.weight"].abs().sum() > 0  # while the head has moved off zero
    adapted = load_adapted_policy(tmp_path / "ALTER")
    state = adapted.state_dict()
    assert all(torch.equal(state[k], v) for k, v in before.items())
    stored = load_weights(tmp_path / "ALTER" / "model.safetensors")[0]
    assert stored and all(k.startswith("head.") for k in stored)  # the checkpoint holds the head only
    assert any(
        v.abs().sum() > 0 for k, v in stored.items() if k.startswith("head.final.linear")
    )  # Delta moved
    assert all(torch.equal(v, base_tensors(files)[k]) for k, v in before.items())  # the file itself untouched
    ft = load_diffusion_policy(tmp_path / "FT-mixed").state_dict()
    assert any(not torch.equal(ft[k], v) for k, v in before.items() if k.startswith("denoiser"))
    fs = json.loads((tmp_path / "FS" / "config.json").read_text())
    assert fs["adapt"]["fs_match"]["head_size"] == "XS" and fs["model"]["d_model"] >= TINY.d_model
    enc = json.loads((tmp_path / "ALTER-enc" / "config.json").read_text())  # ALTER, encoding tuned and held
    assert enc["tuned_base_encoder"] and enc["adapt"]["hold_base_on_replay"]
    tuned = load_weights(tmp_path / "ALTER-enc" / "model.safetensors")[0]
    assert any(not k.startswith("head.") for k in tuned) and not any("frozen" in k for k in tuned)
    assert any(not torch.equal(v, before[k]) for k, v in tuned.items() if k in before)  # the encoding moved


def test_adapt_cli_takes_config_overrides_and_records_them(files, tmp_path, capsys):  # noqa: F811
    common = ["adapt", "--method", "FT-mixed", "--base", str(files["base"]), "--collab", str(files["collab"]),
              "--budget", "4", "--replay", *map(str, files["replay"]), "--steps", "2", "--threads", "1"]  # fmt: skip
    out = tmp_path / "run"
    overrides = ["--override", "train.lr=0.003", "adapt.collab_batch=6"]
    assert main([*common, "--scale", "smoke", "--out", str(out), *overrides]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["lr"] == 0.003 and config["adapt"]["collab_batch"] == 6
    assert config["train"]["batch_size"] == 6 + config["adapt"]["replay_batch"]
    assert config["overrides"] == ["train.lr=0.003", "adapt.collab_batch=6"]
    # a scale file works like a scale name; a misspelt key is refused with its name, before any training
    import yaml

    from alter.config import CONFIG_DIR

    mine = yaml.safe_load((CONFIG_DIR / "smoke.yaml").read_text())
    mine.setdefault("train", {})["lr"] = 0.002
    scale_file = tmp_path / "mine.yaml"
    scale_file.write_text(yaml.safe_dump(mine))
    assert main([*common, "--scale", str(scale_file), "--out", str(tmp_path / "file")]) == 0
    assert json.loads((tmp_path / "file" / "config.json").read_text())["train"]["lr"] == 0.002
    capsys.readouterr()
    bad = tmp_path / "bad"
    assert main([*common, "--scale", "smoke", "--out", str(bad), "--override", "adapt.colab_batch=6"]) == 2
    assert "colab_batch" in capsys.readouterr().err and not bad.exists()


def test_select_picks_the_best_checkpoint_ties_to_the_later_and_exports(files, tmp_path, monkeypatch):  # noqa: F811
    run = tmp_path / "run"
    config = AdaptConfig(steps=6, collab_batch=8, replay_batch=8, checkpoint_every=2, log_every=1, size="XS")
    adapt("ALTER", files["base"], files["collab"], 4, files["replay"], run, scale="smoke", config=config,
          progress=False)  # fmt: skip
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [
        "ema_0000002.safetensors", "ema_0000004.safetensors", "ema_0000006.safetensors"
    ]  # fmt: skip
    selection = selecting.select_checkpoint(run, 3, 1000, task="duo", make_env=make_wide_env, progress=False)
    rates = {c["step"]: c["success_rate"] for c in selection["checkpoints"]}
    assert len(set(rates.values())) == 1 and selection["chosen"]["step"] == 6  # env decides: a tie -> later
    batched = selecting.select_checkpoint(run, 3, 1000, task="duo", make_env=make_wide_env, progress=False,
                                        batch_episodes=2)  # fmt: skip
    assert batched["batch_episodes"] == 2 and selection["batch_episodes"] == 1
    assert [c["per_episode"] for c in batched["checkpoints"]] == [
        c["per_episode"] for c in selection["checkpoints"]
    ]

    real = panels.evaluate_panel
    scores = {"ema_0000002": 2, "ema_0000004": 3, "ema_0000006": 1}

    def scored(path, task, n, seed, **kwargs):
        report = real(path, task, n, seed, **kwargs)
        report["successes"] = scores[str(path).rsplit("/", 1)[-1].split(".")[0]]
        report["success_rate"] = report["successes"] / n
        return report

    monkeypatch.setattr(selecting, "evaluate_panel", scored)
    selection = selecting.select_checkpoint(run, 3, 1000, task="duo", make_env=make_wide_env, progress=False)
    assert selection["chosen"]["step"] == 4
    from alter.checkpoints import export_policy

    export_policy(selection["chosen"]["path"], tmp_path / "selected")
    obs = [{"state": np.ones(5, np.float32), "proprio": np.zeros(3, np.float32)}]
    expected = load_policy(run / "checkpoints" / "ema_0000004.safetensors").act(obs, 3)
    (files["base"] / "model.safetensors").unlink()  # the export is self-contained
    exported = load_policy(tmp_path / "selected")
    assert isinstance(exported, AdaptedPolicy) and np.array_equal(exported.act(obs, 3), expected)


def test_distill_in_the_real_env_writes_a_valid_store_file(tmp_path):
    from alter.envs import PROPRIO_DIM, STATE_DIM
    from alter.models.config import EvalConfig

    model = TINY.replace(state_dim=STATE_DIM, proprio_dim=PROPRIO_DIM, horizon=20)
    torch.manual_seed(0)
    save_policy(DiffusionPolicy(model, EvalConfig(steps=2)), tmp_path / "base")
    assert main(["distill", "--policy", str(tmp_path / "base"), "--task", "place_return", "--episodes", "2",
                 "--seed", "4000", "--out", str(tmp_path / "replay.hdf5"), "--keep-failed",
                 "--max-steps", "20"]) == 0  # fmt: skip
    meta = validate(tmp_path / "replay.hdf5", task="place_return")
    assert meta["n_demos"] == 2 and meta["max_steps"] == 20 and "success_rate" in meta
    demo = read_demo(tmp_path / "replay.hdf5", 1)
    assert demo["attrs"]["mode"] == "forward_pad1" and demo["obs"]["agent0_state"].shape == (20, STATE_DIM)


def test_real_env_panel_on_two_workers_matches_one_process(tmp_path, monkeypatch):
    """With workers the parent takes the task's modes and cap from alter.envs.scene and builds no env;
    the panel is the one a single process runs."""
    from alter.envs import ENV_CLASSES, PROPRIO_DIM, STATE_DIM, scene
    from alter.models.config import EvalConfig

    assert {task: cls.MODES for task, cls in ENV_CLASSES.items()} == scene.TASK_MODES
    model = TINY.replace(state_dim=STATE_DIM, proprio_dim=PROPRIO_DIM, horizon=20)
    torch.manual_seed(0)
    save_policy(DiffusionPolicy(model, EvalConfig(steps=2, max_steps=12)), tmp_path / "base")
    import alter.envs

    built = []
    real = alter.envs.make
    monkeypatch.setattr(alter.envs, "make", lambda *a, **k: built.append(a) or real(*a, **k))
    one = panels.evaluate_panel(tmp_path / "base", "place_return", 2, 7, progress=False)
    assert built == [("place_return",)]  # one process: its env
    built.clear()
    two = panels.evaluate_panel(tmp_path / "base", "place_return", 2, 7, workers=2, progress=False)
    assert built == []  # two workers: the parent built none (spawned workers use the real factory)
    strip = lambda r: [{k: v for k, v in e.items() if k != "wall_s"} for e in r["per_episode"]]  # noqa: E731
    assert strip(one) == strip(two) and one["config_hash"] == two["config_hash"]
    assert one["modes"] == two["modes"] == list(scene.PLACE_MODES) and one["eval"]["max_steps"] == 12


def _two_arm_base(tmp_path, monkeypatch) -> list:
    """A tiny base with the envs' state and proprio widths saved at tmp_path/base; returns the list
    to which every DiffusionPolicy.act call appends the states of its rows."""
    from alter.envs import PROPRIO_DIM, STATE_DIM
    from alter.models.config import EvalConfig

    model = TINY.replace(state_dim=STATE_DIM, proprio_dim=PROPRIO_DIM, horizon=20)
    torch.manual_seed(0)
    save_policy(DiffusionPolicy(model, EvalConfig(steps=2)), tmp_path / "base")
    seen: list = []
    real_act = DiffusionPolicy.act

    def act(self, obs, *args, **kwargs):
        seen.append([o["state"] for o in obs])
        return real_act(self, obs, *args, **kwargs)

    monkeypatch.setattr(DiffusionPolicy, "act", act)
    return seen


def test_hidden_partner_objects_leave_an_rgb_policys_camera(tmp_path, monkeypatch):
    """An RGB policy (the paper's observations) with `hide_partner`: the hidden arm's first image is
    re-rendered without the partner's objects, so it differs from the plain panel's, while the other
    arm's image and both arms' proprio are the same as there."""
    from alter.envs import PROPRIO_DIM
    from alter.models.config import EvalConfig, ModelConfig

    model = ModelConfig(obs_keys=("rgb", "proprio"), image_size=32, resnet_width=16, proprio_dim=PROPRIO_DIM,
                        d_model=32, depth=1, heads=2, ff_dim=64, horizon=20)  # fmt: skip
    torch.manual_seed(0)
    save_policy(DiffusionPolicy(model, EvalConfig(steps=2)), tmp_path / "base")
    seen: list = []
    real_act = DiffusionPolicy.act

    def act(self, obs, *args, **kwargs):
        seen.append([(o["rgb"].copy(), o["proprio"].copy()) for o in obs])
        return real_act(self, obs, *args, **kwargs)

    monkeypatch.setattr(DiffusionPolicy, "act", act)
    sampling = EvalConfig(steps=2, max_steps=15)
    panels.evaluate_panel(tmp_path / "base", "place_wipe", 1, 5, progress=False, sampling=sampling)
    (plain0, proprio0), (plain1, proprio1) = seen[0]
    seen.clear()
    hidden = panels.evaluate_panel(tmp_path / "base", "place_wipe", 1, 5, progress=False, hide_partner=[0],
                                    sampling=sampling)  # fmt: skip
    (hidden0, hproprio0), (same1, hproprio1) = seen[0]
    assert hidden0.shape == plain0.shape == (32, 32, 3) and (hidden0 != plain0).any()
    np.testing.assert_array_equal(same1, plain1)
    np.testing.assert_array_equal(hproprio0, proprio0)
    np.testing.assert_array_equal(hproprio1, proprio1)
    assert hidden["hide_partner"] == [0]


def test_ceiling_panels_hand_arms_to_the_scripted_expert(tmp_path, monkeypatch, capsys):
    """`expert_agents`: the scripted experts alone succeed in the two-arm task without calling the
    policy; beside one scripted arm the policy plans for its own arm only; the panel records who drove."""
    from alter.models.config import EvalConfig

    seen = _two_arm_base(tmp_path, monkeypatch)
    experts = panels.evaluate_panel(
        tmp_path / "base", "place_wipe", 1, 5, progress=False, expert_agents=(1, 0)
    )
    assert seen == [] and experts["successes"] == 1 and experts["expert_agents"] == [0, 1]
    assert experts["per_episode"][0]["subgoals"]["wiped"]
    partner = panels.evaluate_panel(
        tmp_path / "base", "place_wipe", 2, 5, progress=False, expert_agents=[1], batch_episodes=2,
        sampling=EvalConfig(steps=2, max_steps=30),
    )  # fmt: skip
    assert seen and {len(rows) for rows in seen} == {2}  # one row per episode: robot 0's, never robot 1's
    assert partner["expert_agents"] == [1] and partner["per_episode"][0]["length"] == 30
    plain = panels.evaluate_panel(tmp_path / "base", "place_wipe", 2, 5, progress=False, batch_episodes=2,
                                   sampling=EvalConfig(steps=2, max_steps=30))  # fmt: skip
    assert plain["expert_agents"] == [] and plain["config_hash"] != partner["config_hash"]
    out = tmp_path / "bad.json"
    assert main(["evaluate", "--policy", str(tmp_path / "base"), "--task", "place_return", "--episodes", "1",
                 "--seed", "5", "--expert-agents", "1", "--out", str(out)]) == 2  # fmt: skip
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("[robosuite")]
    assert len(err) == 1 and "--expert-agents" in err[0] and not out.exists()


def test_hidden_partner_objects_reach_the_policy_as_absent(tmp_path, monkeypatch, capsys):
    """`hide_partner`: the named policy arms get their state without the partner's objects, the others
    the full state; the panel records it in its identity; bad requests are one line, exit 2."""
    from alter.envs import observations as O
    from alter.models.config import EvalConfig

    seen = _two_arm_base(tmp_path, monkeypatch)
    sampling = EvalConfig(steps=2, max_steps=15)
    hidden = panels.evaluate_panel(tmp_path / "base", "place_wipe", 1, 5, progress=False, hide_partner=[0],
                                    sampling=sampling)  # fmt: skip
    robot0, robot1 = seen[0]
    sponge = [O.STATE_SLICES[name] for name in O.SPONGE_FIELDS]
    tray = [O.STATE_SLICES[name] for name in O.TRAY_FIELDS]
    assert not any(robot0[s].any() for s in sponge) and any(robot0[s].any() for s in tray)
    assert any(robot1[s].any() for s in tray)  # robot 1 still sees the tray
    assert hidden["hide_partner"] == [0]
    plain = panels.evaluate_panel(tmp_path / "base", "place_wipe", 1, 5, progress=False, sampling=sampling)
    assert plain["hide_partner"] == [] and plain["config_hash"] != hidden["config_hash"]
    seen.clear()
    beside = panels.evaluate_panel(tmp_path / "base", "place_wipe", 1, 5, progress=False, hide_partner=[1],
                                    expert_agents=[0], sampling=sampling)  # fmt: skip
    assert {len(rows) for rows in seen} == {1} and not any(seen[0][0][s].any() for s in tray)
    assert beside["expert_agents"] == [0] and beside["hide_partner"] == [1]
    base = ["evaluate", "--policy", str(tmp_path / "base"), "--episodes", "1", "--seed", "5"]
    for extra, word in (
        (["--task", "place_return", "--hide-partner-objects", "0"], "place_wipe"),
        (["--task", "place_wipe", "--hide-partner-objects", "1", "--expert-agents", "1"], "scripted arm"),
        (["--task", "place_wipe", "--hide-partner-objects", "2"], "agents 0..1"),
    ):
        out = tmp_path / "bad.json"
        assert main([*base, *extra, "--out", str(out)]) == 2
        err = [
            line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("[robosuite")
        ]
        assert len(err) == 1 and "--hide-partner-objects" in err[0] and word in err[0] and not out.exists()


@pytest.mark.parametrize("zero_inputs", [False, True])
def test_adapt_starts_alters_head_as_configured(files, tmp_path, zero_inputs):  # noqa: F811
    """adapt.zero_head_inputs reaches the head (its input pathways start at zero or random) and is
    recorded in the run's config; Delta starts at zero either way (tests/test_residual.py)."""
    from alter.checkpoints import load_policy

    out = tmp_path / "run"
    args = ["adapt", "--method", "ALTER", "--size", "XS", "--base", str(files["base"]), "--collab",
            str(files["collab"]), "--budget", "4", "--replay", *map(str, files["replay"]), "--steps", "1",
            "--threads", "1", "--scale", "smoke", "--out", str(out),
            "--override", f"adapt.zero_head_inputs={str(zero_inputs).lower()}"]  # fmt: skip
    assert main(args) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["adapt"]["zero_head_inputs"] is zero_inputs
    head = load_policy(out).head
    assert head.config.zero_inputs is zero_inputs
    # one AdamW step at lr 1e-3 moves a weight by at most ~1e-3: a zero start stays near zero
    assert (head.chunk_proj.weight.abs().max() < 0.01) == zero_inputs


def test_tune_base_encoder_trains_the_bases_encoding_beside_the_head_and_no_more(files, tmp_path, capsys):  # noqa: F811
    """--tune-base-encoder (ALTER only): the base's tokeniser and encoder blocks move, its decoder and
    the base file do not; the checkpoint holds the head and the tuned tensors, and loading lays them
    over the base."""
    from alter.policy import TUNABLE_BASE

    before = base_tensors(files)
    out = tmp_path / "tuned"
    argv = ["adapt", "--method", "ALTER", "--base", str(files["base"]), "--collab", str(files["collab"]),
            "--budget", "4", "--replay", *map(str, files["replay"]), "--size", "XS", "--scale", "smoke",
            "--steps", "3", "--threads", "1", "--tune-base-encoder"]  # fmt: skip
    assert main([*argv, "--out", str(out)]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["tuned_base_encoder"] is True
    stored = load_weights(out / "model.safetensors")[0]
    tuned = {k for k in before if k.startswith(TUNABLE_BASE)}
    assert tuned and set(stored) == tuned | {k for k in stored if k.startswith("head.")}
    moved = {k for k in tuned if not torch.equal(stored[k], before[k])}
    assert moved and all(k.startswith(TUNABLE_BASE) for k in moved)
    policy = load_adapted_policy(out)
    state = policy.state_dict()
    for k, v in before.items():  # the tuned tensors from the checkpoint, the rest the base's
        assert torch.equal(state[k], stored[k] if k in tuned else v), k
    assert all(torch.equal(v, base_tensors(files)[k]) for k, v in before.items())  # the base file untouched
    plain = tmp_path / "plain"  # without the flag: the head only, as before
    assert main([*argv[:-1], "--out", str(plain)]) == 0
    assert "tuned_base_encoder" not in json.loads((plain / "config.json").read_text())
    assert all(k.startswith("head.") for k in load_weights(plain / "model.safetensors")[0])
    capsys.readouterr()
    ft = ["adapt", "--method", "FT-mixed", *argv[3:], "--out", str(tmp_path / "ft")]
    assert main(ft) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("[robosuite")]
    assert len(err) == 1 and "--tune-base-encoder" in err[0] and "ALTER only" in err[0]
    assert not (tmp_path / "ft" / "model.safetensors").exists()


def test_hold_base_on_replay_penalises_the_tuned_encodings_drift_on_replay_rows(files, tmp_path, capsys):  # noqa: F811
    """--hold-base-on-replay (with --tune-base-encoder): the replay term is lambda ||D_phi - D_base||^2
    with D_base the pretrained base's, so it is ||F||^2 while the tuned encoding equals the base's
    and grows when the encoding drifts; the frozen copy stays out of the checkpoints."""
    from alter.checkpoints import fresh_adapted_policy
    from alter.methods import REPLAY, alter_loss_terms, replay_loss
    from alter.models.config import TrainConfig
    from alter.models.sizing import head_config

    base = load_diffusion_policy(files["base"])
    policy = fresh_adapted_policy(files["base"], head_config(base.model_config, "XS"))
    policy.tune_base_encoder()
    policy.hold_base_on_replay()
    frozen = policy.frozen_encoding
    assert not any(p.requires_grad for p in frozen.parameters())
    # the copy is the encoding only and outside the registry: not counted, averaged or saved
    assert not hasattr(frozen, "decoder") and not any("frozen" in name for name in policy.state_dict())
    assert sum(p.numel() for p in policy.parameters()) == sum(p.numel() for p in base.parameters()) + sum(
        p.numel() for p in policy.head.parameters()
    )
    assert policy.double().frozen_encoding.encoder[0].parameters().__next__().dtype == torch.float64
    policy.float()
    rng = np.random.default_rng(0)
    streams = read_streams(files["replay"], policy.model_config.obs_keys)
    rows = 8
    batch = {key: torch.from_numpy(np.stack([s.obs[key][0] for s in streams[:1]] * rows)).float()
             for key in policy.model_config.obs_keys}  # fmt: skip
    batch["state"] = batch["state"] + torch.from_numpy(rng.normal(0, 0.01, batch["state"].shape)).float()
    batch["actions"] = torch.rand(rows, policy.model_config.horizon, 7) * 2 - 1
    batch["source"] = torch.tensor([REPLAY] * rows)
    config = TrainConfig(random_crop=False)
    with torch.no_grad():
        for p in policy.head.parameters():
            p.add_(0.05 * torch.randn_like(p))
    held = alter_loss_terms(policy, batch, config, 1.0, torch.Generator().manual_seed(1))["replay"]
    policy.release_base_hold()  # the plain variant's replay term: ||F||^2
    plain = alter_loss_terms(policy, batch, config, 1.0, torch.Generator().manual_seed(1))["replay"]
    torch.testing.assert_close(held, plain, rtol=1e-5, atol=1e-7)  # the encoding has not moved yet
    policy.hold_base_on_replay()
    with torch.no_grad():  # the tuned encoding drifts: the held term sees it, the plain one does not
        for name, p in policy.named_parameters():
            if name.startswith("denoiser.network.observation."):
                p.add_(0.05 * torch.randn_like(p))
    drifted = alter_loss_terms(policy, batch, config, 1.0, torch.Generator().manual_seed(1))["replay"]
    frozen = policy.frozen_encoding
    policy.release_base_hold()
    blind = alter_loss_terms(policy, batch, config, 1.0, torch.Generator().manual_seed(1))["replay"]
    policy.__dict__["frozen_encoding"] = frozen
    assert abs(float(drifted.detach() - blind.detach())) > 1e-3 * float(blind.detach())
    # the same number straight from its definition: lambda(sigma) ||D_phi - D_base||^2
    from alter.pretrain import training_inputs

    g = torch.Generator().manual_seed(1)
    obs, x = training_inputs(policy, batch, config, g)
    sigma = edm.sample_training_sigma(rows, g, config.p_mean, config.p_std)
    noised = x + edm._per_sample(sigma, x) * torch.randn(x.shape, generator=g)
    with torch.no_grad():
        adapted = policy.adapted_denoise(noised, sigma, policy.encode(obs))
        reference = policy.frozen_base_prediction(noised, sigma, obs)
    direct = (edm.loss_weight(sigma).reshape(-1, 1, 1) * (adapted - reference) ** 2).mean()
    torch.testing.assert_close(drifted.detach(), direct, rtol=1e-4, atol=1e-7)
    assert replay_loss(torch.zeros(2, 3)) == 0

    out = tmp_path / "held"
    argv = ["adapt", "--method", "ALTER", "--base", str(files["base"]), "--collab", str(files["collab"]),
            "--budget", "4", "--replay", *map(str, files["replay"]), "--size", "XS", "--scale", "smoke",
            "--steps", "2", "--threads", "1", "--tune-base-encoder", "--hold-base-on-replay", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert json.loads((out / "config.json").read_text())["adapt"]["hold_base_on_replay"] is True
    assert not any("frozen" in k for k in load_weights(out / "model.safetensors")[0])
    assert isinstance(load_adapted_policy(out), AdaptedPolicy)
    capsys.readouterr()
    lone = [a for a in argv if a != "--tune-base-encoder"]
    lone[-1] = str(tmp_path / "lone")
    assert main(lone) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("[robosuite")]
    assert len(err) == 1 and "--hold-base-on-replay" in err[0] and "--tune-base-encoder" in err[0]
    assert not (tmp_path / "lone").exists()
