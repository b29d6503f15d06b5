"""`alter bench episode-ends|plan-consistency|denoiser-fit|action-noise|eval-scaling|panel-profile|gpu-estimate`
(alter.diagnostics, alter.cost): each writes its JSON, with figures that follow from what it measures."""

import json

import pytest
import torch

from alter.checkpoints import load_policy, save_policy
from alter.cli import main
from alter.config import load_config
from alter.cost import eval_scaling
from alter.diagnostics import ENDS, failure_class
from alter.errors import AlterError
from alter.models.config import EvalConfig, ModelConfig
from alter.policy import DiffusionPolicy
from alter.study import METHODS, PLACE_RETURN, WIPE_RETURN, scale_runs


def env_policy(tmp_path, steps=2, **sampling) -> str:
    """An untrained policy with the envs' observation sizes; with enough sampler steps its actions are
    N(0.2, 0.1^2) per dim (F == 0 at init: the sampler returns the normaliser's mean + std z)."""
    from alter.envs import PROPRIO_DIM, STATE_DIM

    model = ModelConfig(obs_keys=("state", "proprio"), state_dim=STATE_DIM, proprio_dim=PROPRIO_DIM,
                        d_model=32, depth=1, heads=2, ff_dim=64, horizon=20)  # fmt: skip
    torch.manual_seed(0)
    policy = DiffusionPolicy(model, EvalConfig(steps=steps, **sampling))
    policy.normalisers["actions"].mean.fill_(0.2)
    policy.normalisers["actions"].std.fill_(0.1)
    save_policy(policy, tmp_path / "policy")
    return str(tmp_path / "policy")


def run(argv, out) -> dict:
    assert main([*argv, "--out", str(out)]) == 0
    return json.loads(out.read_text())


def test_gpu_estimate_counts_every_run_of_the_scale(tmp_path):
    adapt = load_config("smoke")["adapt"]
    report = run(
        ["bench", "gpu-estimate", "--scale", "smoke", "--tflops", "1", "--rates", ""], tmp_path / "gpu.json"
    )
    runs, flops, hours = report["runs"], report["train_flops_per_sample"], report["training_gpu_hours"]
    for name in adapt["methods"]:
        assert runs[name]["jobs"] == sum(run.startswith(f"{name}/") for run in scale_runs(adapt))
        rows = adapt["collab_batch"] + (adapt["replay_batch"] if METHODS[name].uses_replay else 0)
        assert runs[name]["batch"] == rows and runs[name]["steps"] == adapt["steps"]
    assert sum(runs[name]["jobs"] for name in adapt["methods"]) == len(scale_runs(adapt))
    assert runs["base"]["jobs"] == 1
    for name, entry in runs.items():
        expected = (
            entry["jobs"] * entry["steps"] * entry["batch"] * flops[entry["flops_per_sample"]] / 1e12 / 3600
        )
        assert hours[name] == pytest.approx(expected)
    assert hours["total"] == pytest.approx(sum(v for k, v in hours.items() if k != "total"))
    size = adapt["size"]
    # ALTER runs its base forward only and trains the head; FS is a bigger network than the base
    assert 0 < flops[f"ALTER_{size}"] < flops["base"] < flops[f"FS_{size}"]
    assert report["inference_flops_per_chunk"] > 0 and report["head_size"] == size
    panels, n = load_config("smoke")["panels"], len(scale_runs(adapt))
    assert report["episodes"]["coordination"] == n * panels["coordination_episodes"]
    assert report["episodes"]["source"] == (n + 1) * 2 * panels["source_episodes"]


def test_failure_classes_are_tried_in_order():
    base = {"wiped": True, "first_lifted_step": 3, "object_height_cm": 0.0, "finger_gap_cm": 8.5,
            "object_tilt_deg": 2.0}  # fmt: skip
    assert failure_class(base | {"wiped": False}, WIPE_RETURN) == "not_wiped"
    assert failure_class(base | {"first_lifted_step": None}, PLACE_RETURN) == "never_lifted"
    held = base | {"object_height_cm": 5.0, "finger_gap_cm": 3.0, "object_tilt_deg": 60.0}
    assert failure_class(held, PLACE_RETURN) == "tray_held"
    assert failure_class(base | {"object_tilt_deg": 60.0}, WIPE_RETURN) == "sponge_tipped"
    assert failure_class(base, WIPE_RETURN) == "sponge_off_pad"
    assert failure_class(base | {"object_height_cm": 3.0}, PLACE_RETURN) == "other"


def test_episode_ends_of_the_expert_and_of_a_policy_stop_at_the_panel_cap(tmp_path):
    expert = run(["bench", "episode-ends", "--expert", "--task", PLACE_RETURN, "--episodes", "2",
                  "--max-steps", "12", "--action-noise", "0.1"], tmp_path / "expert.json")  # fmt: skip
    assert expert["policy"] == "expert" and expert["expert_noise"]["action_noise"] == 0.1
    assert expert["eval"]["max_steps"] == 12 and len(expert["rows"]) == 2
    for row in expert["rows"]:  # 12 steps: the expert has not lifted the tray yet
        assert row["length"] == 12 and row["capped"] and row["end"] == "never_lifted"
    assert expert["ends"] == {"never_lifted": 2} and expert["successes"] == 0

    # the policy's eval.max_steps caps its episodes unless --max-steps says otherwise (alter evaluate)
    policy = env_policy(tmp_path, max_steps=9)
    ends = run(["bench", "episode-ends", "--policy", policy, "--task", WIPE_RETURN, "--episodes", "2"],
               tmp_path / "policy.json")  # fmt: skip
    assert ends["eval"]["max_steps"] == 9 and ends["eval"]["steps"] == 2
    assert [row["length"] for row in ends["rows"]] == [9, 9]
    assert [row["mode"] for row in ends["rows"]] == sorted(row["mode"] for row in ends["rows"])
    assert sum(ends["ends"].values()) == 2 and set(ends["ends"]) <= set(ENDS[WIPE_RETURN])
    assert all("first_wiped_step" in row and row["first_tipped_step"] is None for row in ends["rows"])
    shorter = run(["bench", "episode-ends", "--policy", policy, "--task", WIPE_RETURN, "--episodes", "1",
                   "--max-steps", "4"], tmp_path / "short.json")  # fmt: skip
    assert shorter["eval"]["max_steps"] == 4 and shorter["rows"][0]["length"] == 4


@pytest.fixture
def rollouts(tmp_path):
    """A rollout file of `alter distill` by env_policy (its actions: the policy's own samples)."""
    policy = env_policy(tmp_path, steps=30, replan_every=5)
    out = tmp_path / "replay.hdf5"
    assert main(["distill", "--policy", policy, "--task", PLACE_RETURN, "--episodes", "2", "--seed", "4000",
                 "--out", str(out), "--keep-failed", "--max-steps", "20"]) == 0  # fmt: skip
    return policy, out


def test_plan_consistency_and_denoiser_fit_of_a_policy_that_ignores_its_observation(rollouts, tmp_path):
    policy, data = rollouts
    plans = run(["bench", "plan-consistency", "--policy", policy, "--data", str(data), "--episodes", "2"],
                tmp_path / "plans.json")  # fmt: skip
    assert plans["episodes"] == 2 and plans["replan_every"] == 5
    assert sorted(plans["z_squared_gap_by_offset"]) == ["0", "1", "2", "3", "4"]
    assert all(len(dims) == 7 for dims in plans["z_squared_gap_by_offset_and_dim"].values())
    # executed and fresh actions are independent N(0, 1) in z units: their squared gap is 2 on average
    gaps = list(plans["z_squared_gap_by_offset"].values())
    assert sum(gaps) / len(gaps) == pytest.approx(2.0, abs=0.6)

    fit = run(["bench", "denoiser-fit", "--policy", policy, "--data", str(data), "--rows", "64",
               "--sigmas", "0.05", "50"], tmp_path / "fit.json")  # fmt: skip
    assert fit["rows"] == 64 and str(data) in fit["data"] and len(fit["sampled_mse_per_dim"]) == 7
    assert fit["action_variance"] == pytest.approx(1.0, abs=0.35)
    # D = x / (1 + sigma^2) (F == 0, sigma_data 1): almost the noisy chunk at small sigma, 0 at large
    assert fit["one_step_mse"]["0.05"] < 0.01
    assert fit["one_step_mse"]["50.0"] == pytest.approx(fit["action_variance"], abs=0.25)
    assert fit["sampled_chunk_mse"] == pytest.approx(2 * fit["action_variance"], abs=0.6)


def test_action_noise_open_and_closed_loop(tmp_path):
    demos = tmp_path / "demos.hdf5"
    assert main(["demos", "--task", PLACE_RETURN, "--episodes", "1", "--seed", "0", "--out", str(demos)]) == 0
    open_loop = run(["bench", "action-noise", "--demos", str(demos), "--episodes", "1", "--sigmas", "0", "1"],
                    tmp_path / "open.json")  # fmt: skip
    assert (
        open_loop["mode"] == "open_loop" and open_loop["task"] == PLACE_RETURN and open_loop["demos_sha256"]
    )
    assert open_loop["results"]["0.0"] == {"successes": 1, "episodes": 1}  # a replay without noise succeeds
    assert open_loop["results"]["1.0"]["successes"] == 0  # every action drowned in noise
    noisy = tmp_path / "noisy.hdf5"
    assert main(["demos", "--task", PLACE_RETURN, "--episodes", "1", "--seed", "0", "--out", str(noisy),
                 "--action-noise", "0.05"]) == 0  # fmt: skip
    assert main(["bench", "action-noise", "--demos", str(noisy), "--out", str(tmp_path / "x.json")]) == 2

    closed = run(["bench", "action-noise", "--expert", PLACE_RETURN, "--episodes", "2", "--sigmas", "0",
                  "--correlation", "0.5"], tmp_path / "closed.json")  # fmt: skip
    result = closed["results"]["0.0"]
    assert closed["mode"] == "closed_loop" and closed["correlation"] == 0.5
    assert result["successes"] == result["episodes"] == 2 == sum(result["successes_per_mode"].values())


def test_panel_profile_splits_the_wall_time_and_counts_every_step(tmp_path):
    policy = env_policy(tmp_path)
    report = run(["bench", "panel-profile", "--policy", policy, "--task", PLACE_RETURN, "--episodes", "3",
                  "--batch-episodes", "2", "--max-steps", "7"], tmp_path / "profile.json")  # fmt: skip
    assert report["env_steps"] == 3 * 7 and report["successes"] == 0  # an untrained policy runs to the cap
    # one advance per env step; groups of 2 + 1 episodes: 7 rounds each, replanning every 15 steps,
    # so the envs are observed at their resets only
    assert report["env_step_calls"] == 21 and report["policy_calls"] == 2 and report["env_observe_calls"] == 3
    assert 0 < report["env_observe_s"] < report["env_step_s"]
    assert report["wall_s"] > report["policy_s"] + report["env_step_s"] > 0 and report["other_s"] > 0
    assert report["policy_share"] + report["panel_over_env_rate"] < 1
    assert report["panel_steps_per_s"] == pytest.approx(21 / report["wall_s"])
    assert report["sampler"] == "heun"  # the checkpoint's own
    euler = run(["bench", "panel-profile", "--policy", policy, "--task", PLACE_RETURN, "--episodes", "1",
                 "--max-steps", "3", "--sampler", "euler"], tmp_path / "euler.json")  # fmt: skip
    assert euler["sampler"] == "euler" and euler["sampler_steps"] == report["sampler_steps"]
    fewer = run(["bench", "panel-profile", "--policy", policy, "--task", PLACE_RETURN, "--episodes", "1",
                 "--max-steps", "3", "--sampler-steps", "1"], tmp_path / "fewer.json")  # fmt: skip
    assert fewer["sampler"] == "heun" and fewer["sampler_steps"] == 1 != report["sampler_steps"]
    assert not report["onednn"] and not euler["onednn"]
    if torch.backends.mkldnn.is_available():
        fast = run(["bench", "panel-profile", "--policy", policy, "--task", PLACE_RETURN, "--episodes", "1",
                    "--max-steps", "3", "--onednn"], tmp_path / "onednn.json")  # fmt: skip
        assert fast["onednn"] and fast["env_steps"] == 3 and fast["policy_calls"] == 1


def test_eval_scaling_times_every_setting_and_caps_at_the_scales_max_steps(tmp_path):
    policy = env_policy(tmp_path)
    report = run(["bench", "eval-scaling", "--policy", policy, "--task", PLACE_RETURN, "--episodes", "2",
                  "--workers", "1", "--repeats", "2", "--batch-episodes", "1", "2", "--max-steps", "6"],
                 tmp_path / "scaling.json")  # fmt: skip
    assert list(report["runs"]) == ["workers=1,batch=1", "workers=1,batch=2"] and report["max_steps"] == 6
    for entry in report["runs"].values():
        assert len(entry["wall_s"]) == 2 and entry["median_wall_s"] > 0 and entry["successes"] == [0]
    assert report["speedup"]["workers=1,batch=1"] == 1.0
    # the settings take turns in every round; a speed-up is the median of the rounds' own ratios
    logged = []
    paired = eval_scaling(policy, PLACE_RETURN, 1, workers=(1,), repeats=3, max_steps=4, jobs=(1, 2),
                          log=logged.append)  # fmt: skip
    rounds = [line.rsplit(":", 1)[0] for line in logged if line.startswith("round ")]
    assert rounds == [f"round {r}/3, workers=1,batch=1{jobs}" for r in (1, 2, 3) for jobs in ("", ",jobs=2")]
    one, two = (paired["runs"][key]["wall_s"] for key in ("workers=1,batch=1", "workers=1,batch=1,jobs=2"))
    assert paired["runs"]["workers=1,batch=1,jobs=2"]["jobs"] == 2
    assert paired["speedup"]["workers=1,batch=1,jobs=2"] == pytest.approx(
        sorted(2 * a / b for a, b in zip(one, two, strict=True))[1]
    )
    with pytest.raises(AlterError, match="one process per panel"):
        eval_scaling(policy, PLACE_RETURN, 1, workers=(1, 2), jobs=(1, 2))
    smoke = load_config("smoke")["sim"]["max_steps"][PLACE_RETURN]
    default = run(["bench", "eval-scaling", "--policy", policy, "--episodes", "1", "--workers", "1",
                   "--repeats", "1", "--scale", "smoke"], tmp_path / "default.json")  # fmt: skip
    assert default["max_steps"] == smoke and default["task"] == PLACE_RETURN


def test_probe_replays_the_panel_episode_and_asks_each_policy_with_and_without_the_partner(tmp_path, capsys):
    from alter.study import COLLAB_TASK

    policy = env_policy(tmp_path)
    panel = run(["evaluate", "--policy", policy, "--task", COLLAB_TASK, "--episodes", "2", "--seed", "3",
                 "--max-steps", "20"], tmp_path / "panel.json")  # fmt: skip
    probe = ["bench", "probe", "--panel", str(tmp_path / "panel.json"), "--samples", "4"]
    reads = load_policy(policy)  # off its zero-initialised output, so that the observation matters
    with torch.no_grad():
        for p in reads.network.parameters():
            p.add_(0.05 * torch.randn_like(p))
    save_policy(reads, tmp_path / "reads")
    named = [f"a={policy}", f"b={policy}", f"reads={tmp_path / 'reads'}"]
    report = run(
        [*probe, "--episode", "1", "--times", "0", "7", "--policies", *named], tmp_path / "probe.json"
    )
    episode = panel["per_episode"][1]
    assert (report["seed"], report["mode"], report["length"]) == (episode["seed"], episode["mode"], 20)
    assert report["success"] == episode["success"] and report["eval"]["steps"] == panel["eval"]["steps"]
    assert [row["t"] for row in report["rows"]] == [0, 7] and report["rollout"] == policy
    for row in report["rows"]:
        assert row["grasp_distance_cm"] > 0 and set(row["policies"]) == {"a", "b", "reads"}
        cells = row["policies"]["a"]
        # an untrained policy ignores its observation (F == 0): the same chunks with the partner hidden
        assert cells["full"] == cells["partner_hidden"] == row["policies"]["b"]["full"]
        assert -1 <= cells["full"]["gripper_mean"] <= 1 and cells["full"]["toward_std"] > 0
        reading = row["policies"]["reads"]  # one that reads it sees the partner's objects go
        assert reading["full"]["toward_mean"] != reading["partner_hidden"]["toward_mean"]
    capsys.readouterr()
    for bad, words in [
        (["--episode", "2", "--times", "0", "--policies", f"a={policy}"], ["episode 2", "0 ... 1"]),
        (["--episode", "0", "--times", "20", "--policies", f"a={policy}"], ["times [20]", "0 ... 19"]),
        (["--episode", "0", "--times", "0", "--policies", policy], ["NAME=DIR"]),
    ]:
        assert main([*probe, *bad, "--out", str(tmp_path / "bad.json")]) == 2
        err = [
            line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("[robosuite")
        ]
        assert len(err) == 1 and all(w in err[0] for w in words), err
    assert not (tmp_path / "bad.json").exists()
