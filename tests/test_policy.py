"""DiffusionPolicy.act and decentralised rollouts / evaluation panels against a fake env."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from alter.checkpoints import load_diffusion_policy, save_policy
from alter.errors import AlterError
from alter.models.config import EvalConfig, ModelConfig
from alter.panels import evaluate_panel, make_panel
from alter.policy import DiffusionPolicy
from alter.rollout import run_episode

TINY = ModelConfig(
    obs_keys=("state", "proprio"),
    state_dim=4,
    proprio_dim=2,
    d_model=32,
    depth=1,
    heads=2,
    ff_dim=64,
    horizon=5,
)


def observation(agent: int, seed: int = 0, t: int = 0) -> dict[str, np.ndarray]:
    return {"state": np.array([agent, seed % 97, t, 0.0], np.float32), "proprio": np.zeros(2, np.float32)}


class FakeEnv:
    """The alter.envs contract in miniature. Success iff the env seed is even; 2 agents on 'duo'.

    It checks that every agent's action is (7,) and was computed from that agent's observation
    when the policy is the `EchoPolicy` below (action[0] == agent index).
    """

    def __init__(self, task, robot="Kinova3", obs=("state",), image_size=84, max_steps=23, fail_at_seed=None):
        self.n_agents = 2 if task == "duo" else 1
        self.modes = ["left", "right", "up"]
        self.max_steps = max_steps
        self.fail_at_seed = fail_at_seed
        self.checks_echo = False

    def reset(self, seed=None, mode=None):
        assert mode in self.modes
        if seed == self.fail_at_seed:
            raise RuntimeError("simulated crash")
        self.seed, self.t = seed, 0
        return [observation(i, seed) for i in range(self.n_agents)]

    def step(self, actions):
        assert len(actions) == self.n_agents and all(np.shape(a) == (7,) for a in actions)
        if self.checks_echo:
            assert [a[0] for a in actions] == list(range(self.n_agents))
        self.t += 1
        return [observation(i, self.seed, self.t) for i in range(self.n_agents)], self.t >= self.max_steps, {}

    def success(self):
        return self.seed % 2 == 0

    def subgoals(self):
        return {"even_seed": np.bool_(self.seed % 2 == 0), "steps": np.float32(self.t)}

    def close(self):
        pass


def make_fake_env(task, **kwargs):
    return FakeEnv(task, **kwargs)


class EchoPolicy:
    """act: row i = observation i's agent index in column 0 (what decentralised wiring must deliver)."""

    def __init__(self, horizon=5):
        self.horizon, self.calls = horizon, 0

    def act(self, observations, generator=None):
        self.calls += 1
        out = np.zeros((len(observations), self.horizon, 7), np.float32)
        out[:, :, 0] = np.array([o["state"][0] for o in observations])[:, None]
        return out


def saved_policy(tmp_path, mean=0.2, std=0.1) -> str:
    torch.manual_seed(0)
    policy = DiffusionPolicy(TINY, EvalConfig(steps=3))
    policy.normalisers["actions"].mean.fill_(mean)
    policy.normalisers["actions"].std.fill_(std)
    save_policy(policy, tmp_path / "policy")
    return str(tmp_path / "policy")


def test_untrained_policy_samples_the_unit_gaussian_in_action_units(tmp_path):
    """F == 0 at init makes D = c_skip x, the exact denoiser of N(0, 1): act returns mean + std z."""
    policy = load_diffusion_policy(saved_policy(tmp_path), sampling=EvalConfig(sampler="heun", steps=40))
    chunks = policy.act([observation(i % 2) for i in range(400)], generator=torch.Generator().manual_seed(0))
    assert chunks.shape == (400, 5, 7) and chunks.dtype == np.float32
    assert chunks.mean() == pytest.approx(0.2, abs=0.005)
    assert chunks.std() == pytest.approx(0.1, rel=0.03)


def test_actions_are_clipped_to_the_env_range(tmp_path):
    policy = load_diffusion_policy(saved_policy(tmp_path, mean=0.9, std=1.0))
    chunks = policy.act([observation(0)] * 50, generator=1)
    assert chunks.max() == 1.0 and chunks.min() >= -1.0


def test_a_row_depends_only_on_its_own_observation(tmp_path):
    policy = load_diffusion_policy(saved_policy(tmp_path))
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    a = policy.act([observation(0, 1), observation(1, 2)], generator=3)
    b = policy.act([observation(0, 1), observation(1, 50)], generator=3)
    np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-6)
    assert not np.allclose(a[1], b[1])
    guided = load_diffusion_policy(saved_policy(tmp_path), sampling=EvalConfig(steps=2, guidance=1.5))
    assert np.isfinite(guided.act([observation(0)], generator=0)).all()


def test_checkpoint_errors_are_one_line(tmp_path):
    with pytest.raises(AlterError, match="checkpoint not found; train it first"):
        load_diffusion_policy(tmp_path / "nothing.safetensors")
    policy = load_diffusion_policy(saved_policy(tmp_path))
    with pytest.raises(AlterError, match="observation has no 'proprio'"):
        policy.act([{"state": np.zeros(4, np.float32)}])


def test_panel_is_fixed_by_its_seed_with_modes_spread_evenly():
    modes = ["a", "b", "c", "d"]
    panel = make_panel(10, 42, modes)
    assert panel == make_panel(10, 42, modes) and panel != make_panel(10, 43, modes)
    assert len({e["seed"] for e in panel}) == 10
    counts = [sum(e["mode"] == m for e in panel) for m in modes]
    assert max(counts) - min(counts) <= 1 and sum(counts) == 10


def test_each_agent_executes_its_own_chunk_and_replans():
    env = FakeEnv("duo", max_steps=23)
    env.checks_echo = True
    policy = EchoPolicy(horizon=5)
    result = run_episode(env, policy, seed=4, mode="up", replan_every=3, max_steps=100, generator=None)
    assert result["length"] == 23 and result["success"] and policy.calls == 8  # ceil(23 / 3)
    capped = run_episode(
        FakeEnv("duo"), EchoPolicy(), seed=3, mode="up", replan_every=3, max_steps=10, generator=None
    )
    assert capped["length"] == 10 and not capped["success"]


def test_evaluate_writes_one_json_with_outcomes_and_provenance(tmp_path):
    out = tmp_path / "eval.json"
    report = evaluate_panel(
        saved_policy(tmp_path), "duo", 6, panel_seed=5, out=out, make_env=make_fake_env, progress=False
    )
    on_disk = json.loads(out.read_text())
    assert (
        on_disk["successes"]
        == report["successes"]
        == sum(e["seed"] % 2 == 0 for e in make_panel(6, 5, FakeEnv("duo").modes))
    )
    assert on_disk["episodes"] == 6 and len(on_disk["per_episode"]) == 6
    assert on_disk["success_rate"] == pytest.approx(on_disk["successes"] / 6)
    assert {"success", "length", "mode", "seed"} <= set(on_disk["per_episode"][0])
    assert {"torch", "numpy", "mujoco", "robosuite"} <= set(on_disk["versions"])
    assert len(on_disk["config_hash"]) == 16 and on_disk["wall_time_s"] > 0
    assert all(e["length"] == 23 for e in on_disk["per_episode"])
    # the fields the eval rules' PANEL_VERSION stands for (change both together)
    from alter.data.layout import EPISODE_FIELDS, PANEL_FIELDS

    assert tuple(sorted(on_disk)) == PANEL_FIELDS, (
        "panel fields changed: update alter.data.layout.PANEL_FIELDS"
    )
    assert tuple(sorted(on_disk["per_episode"][0])) == EPISODE_FIELDS
    # the env's sub-goals at each episode's end, as plain JSON types, and their panel totals
    assert on_disk["per_episode"][0]["subgoals"] == {
        "even_seed": on_disk["per_episode"][0]["success"],
        "steps": 23.0,
    }
    assert on_disk["subgoals"] == {
        "episodes": 6,
        "even_seed": report["successes"],
        "steps": {"median": 23.0, "mean": 23.0},
    }


def test_an_interrupted_evaluation_resumes_without_counting_an_episode_twice(tmp_path):
    panel = make_panel(5, 5, FakeEnv("duo").modes)
    crash_seed = panel[3]["seed"]
    resets = []

    def crashing_env(task, **kwargs):
        return FakeEnv(task, fail_at_seed=crash_seed, **kwargs)

    policy = saved_policy(tmp_path)
    out = tmp_path / "eval.json"
    with pytest.raises(RuntimeError, match="simulated crash"):
        evaluate_panel(policy, "duo", 5, 5, out=out, make_env=crashing_env, progress=False)
    # nothing that looks complete; the journal holds the three finished episodes
    assert not out.exists()
    journal = tmp_path / ".eval.json.episodes.jsonl"
    assert len(journal.read_text().splitlines()) == 3
    lines = journal.read_text().splitlines()
    damaged = json.loads(lines[1])
    damaged["result"]["length"] += 1  # still JSON, but no longer what was written
    lines[1] = json.dumps(damaged, sort_keys=True)
    journal.write_text("\n".join(lines) + "\n" + '{"panel": {"torn')  # and a writer killed mid-line
    report = evaluate_panel(policy, "duo", 5, 5, out=out, make_env=counting_env(resets), progress=False)
    assert resets == [panel[i]["seed"] for i in (1, 3, 4)]  # the damaged and the unfinished episodes ran
    assert report["resumed_episodes"] == 2 and not journal.exists()
    fresh = evaluate_panel(policy, "duo", 5, 5, make_env=make_fake_env, progress=False)
    strip = lambda r: [{k: v for k, v in e.items() if k != "wall_s"} for e in r["per_episode"]]  # noqa: E731
    assert strip(report) == strip(fresh) and report["successes"] == fresh["successes"]
    assert [e["index"] for e in json.loads(out.read_text())["per_episode"]] == list(range(5))


def test_a_journal_of_another_panel_is_ignored(tmp_path):
    policy = saved_policy(tmp_path)
    out = tmp_path / "eval.json"
    journal = tmp_path / ".eval.json.episodes.jsonl"
    journal.write_text(json.dumps({"panel": {"config_hash": "other"}, "result": {"index": 0}}) + "\n")
    report = evaluate_panel(policy, "duo", 3, 5, out=out, make_env=make_fake_env, progress=False)
    assert report["resumed_episodes"] == 0 and len(report["per_episode"]) == 3


def counting_env(resets):
    def make(task, **kwargs):
        env = FakeEnv(task, **kwargs)
        reset = env.reset
        env.reset = lambda seed=None, mode=None: resets.append(seed) or reset(seed, mode)
        return env

    return make


def test_parallel_workers_give_the_same_panel_as_one_process(tmp_path):
    policy = saved_policy(tmp_path)
    one = evaluate_panel(policy, "duo", 4, 9, make_env=make_fake_env, progress=False)
    two = evaluate_panel(policy, "duo", 4, 9, workers=2, make_env=make_fake_env, progress=False)
    strip = lambda r: [{k: v for k, v in e.items() if k != "wall_s"} for e in r["per_episode"]]  # noqa: E731
    assert strip(one) == strip(two) and one["config_hash"] == two["config_hash"]


def test_guidance_runs_cond_and_uncond_in_one_batched_call(tmp_path):
    policy = load_diffusion_policy(saved_policy(tmp_path), sampling=EvalConfig(steps=2, guidance=1.5))
    with torch.no_grad():
        for p in policy.parameters():
            p.add_(0.05 * torch.randn_like(p))
    obs = policy.stack_observations([observation(0), observation(1)])
    cond = policy.encode(obs)
    uncond = policy.encode(obs, drop=torch.ones(2, dtype=torch.bool))
    x, sigma = torch.randn(2, 5, 7), torch.full((2,), 0.7)
    with torch.no_grad():
        expected = policy.denoiser(x, sigma, uncond) + 1.5 * (
            policy.denoiser(x, sigma, cond) - policy.denoiser(x, sigma, uncond)
        )
        got = policy.denoise_fn(cond, uncond, 1.5)(x, sigma)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)


def test_benchmark_reports_training_stalls_and_alter_latency():
    """`alter bench policy` on a tiny model: every figure present and in range (no timing asserted)."""
    from alter.benchmarks import BATCHED_CHUNKS, benchmark_policy
    from alter.models.config import TrainConfig

    model = ModelConfig(obs_keys=("state", "proprio"), state_dim=12, proprio_dim=8, d_model=32, depth=1,
                        heads=4, ff_dim=64, horizon=8)  # fmt: skip
    result = benchmark_policy(model, TrainConfig(), EvalConfig(steps=2), train_steps=4, batch_size=8,
                       act_repeats=4, threads=1, head_sizes=["XS"])  # fmt: skip
    train = result["train"]
    assert train["samples_per_s"] > 0 and 0.0 < train["compute_fraction"] <= 1.0
    assert train["data_wait_ms_per_step"] >= 0.0
    infer = result["inference"]
    assert infer["denoiser_calls_per_chunk"] == 3 and infer[f"chunks_x{BATCHED_CHUNKS}_ms"] > 0
    xs = result["alter_inference"]["XS"]
    assert (
        xs["trainable_parameters"] > 0 and xs["chunk_ms_vs_base"] > 0 and xs["base_chunk_ms_alternating"] > 0
    )
    assert xs[f"chunks_x{BATCHED_CHUNKS}_ms_vs_base"] > 0
    base_gflop, head_gflop = infer[f"chunks_x{BATCHED_CHUNKS}_gflop"], xs[f"chunks_x{BATCHED_CHUNKS}_gflop"]
    assert 0 < base_gflop < head_gflop  # the head runs beside the base in every denoiser call
    assert xs[f"chunks_x{BATCHED_CHUNKS}_gflop_vs_base"] == pytest.approx(head_gflop / base_gflop)
    assert infer[f"chunks_x{BATCHED_CHUNKS}_gflop_per_s"] > 0
    assert infer[f"chunks_x{BATCHED_CHUNKS}_page_faults"] >= 0
    if torch.backends.mkldnn.is_available():  # the oneDNN lever, measured beside the default path
        for figures in (infer, xs):
            assert figures[f"chunks_x{BATCHED_CHUNKS}_ms_onednn"] > 0


def test_adaptation_bench_alternates_the_methods_and_pairs_their_rounds(monkeypatch):
    """`alter bench adapt` at the smoke scale: each method trains once per round, in turn; the
    figures are medians over the rounds, and vs_first the median of each round's own ratio."""
    import alter.benchmarks as benchmarks

    order, real_train = [], benchmarks.train

    def counted(policy, loss, sample_batch, config, out, **kwargs):
        order.append(Path(out).name)
        return real_train(policy, loss, sample_batch, config, out, **kwargs)

    monkeypatch.setattr(benchmarks, "train", counted)
    report = benchmarks.benchmark_methods("smoke", ["ALTER", "FT-mixed"], "XS", steps=2, threads=1, rounds=3)
    assert order == ["ALTER-0", "FT-mixed-0", "ALTER-1", "FT-mixed-1", "ALTER-2", "FT-mixed-2"]
    alter, full = report["methods"]["ALTER"], report["methods"]["FT-mixed"]
    for entry in (alter, full):
        assert len(entry["s_per_step_rounds"]) == 3 and entry["rounds"] == 3 and entry["steps_timed"] == 2
        assert entry["s_per_step"] == pytest.approx(sorted(entry["s_per_step_rounds"])[1])
        assert entry["samples_per_s"] == pytest.approx(entry["batch"] / entry["s_per_step"])
    assert alter["vs_first"] == 1.0
    ratios = sorted(f / a for f, a in zip(full["s_per_step_rounds"], alter["s_per_step_rounds"], strict=True))
    assert full["vs_first"] == pytest.approx(ratios[1])
    assert alter["trainable"] < alter["total"] and full["trainable"] == full["total"]


def test_the_flop_count_is_that_of_the_matrix_products():
    from alter.benchmarks import _gflop

    layer, x = torch.nn.Linear(32, 64), torch.randn(16, 32)
    assert _gflop(lambda: layer(x)) == pytest.approx(2 * 16 * 32 * 64 / 1e9)
    assert _gflop(lambda: torch.relu(x)) == 0.0  # elementwise work is not counted


def test_onednn_linears_compute_the_same_layers_to_rounding_and_only_inside_the_block():
    from alter.benchmarks import onednn_linears

    if not torch.backends.mkldnn.is_available():
        pytest.skip("this torch has no oneDNN")
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(24, 512), torch.nn.GELU(), torch.nn.Linear(512, 7))
    x = torch.randn(4, 20, 24)
    with torch.no_grad():
        reference = net(x)
        with onednn_linears(net) as count:
            fast = net(x)
            assert count == 2 and "forward" in vars(net[0])
        again = net(x)
    assert fast.shape == reference.shape == (4, 20, 7)
    torch.testing.assert_close(fast, reference, rtol=1e-5, atol=1e-5)
    assert torch.equal(again, reference) and "forward" not in vars(net[0])  # the default path again


def test_the_latency_ratio_is_the_median_of_alternating_rounds(monkeypatch):
    from alter import benchmarks

    calls, times = [], iter([10.0, 20.0, 30.0, 90.0, 10.0, 30.0])

    def mean_ms(fn, repeats):
        calls.append((fn(), repeats))
        return next(times)

    monkeypatch.setattr(benchmarks, "_mean_ms", mean_ms)
    first, second, ratio = benchmarks._alternating_ratio(lambda: "a", lambda: "b", 4, rounds=3)
    assert calls == [("a", 4), ("b", 4)] * 3  # the two alternate, round by round
    assert (first, second) == (10.0, 30.0) and ratio == 3.0  # medians of 10/30/10, 20/90/30; of 2, 3, 3


def test_page_faults_count_the_fresh_pages_a_call_touches():
    import mmap

    from alter.benchmarks import _page_faults

    def touch_fresh_pages():
        with mmap.mmap(-1, 64 * mmap.PAGESIZE) as region:  # new anonymous pages, mapped on first write
            for page in range(64):
                region[page * mmap.PAGESIZE] = 1

    assert _page_faults(touch_fresh_pages, 3) >= 64
    assert _page_faults(lambda: None, 3) < 64


def test_bench_medians_are_taken_figure_by_figure():
    from alter.commands.policy import median_of

    runs = [{"a": {"ms": 3.0, "n": 19}, "name": "x"}, {"a": {"ms": 1.0, "n": 19}, "name": "x"},
            {"a": {"ms": 2.5, "n": 19}, "name": "x"}]  # fmt: skip
    assert median_of(runs) == {"a": {"ms": 2.5, "n": 19}, "name": "x"}


class DriftEnv(FakeEnv):
    """Outcomes that depend on the sampled actions: an episode ends once the agents' summed action[1]
    leaves [-2, 2] (or at the cap), and succeeds if it left upwards."""

    def reset(self, seed=None, mode=None):
        self.total = 0.0
        return super().reset(seed, mode)

    def step(self, actions):
        observations, capped, info = super().step(actions)
        self.total += float(sum(a[1] for a in actions))
        return observations, capped or abs(self.total) > 2.0, info

    def success(self):
        return self.total > 2.0


def make_drift_env(task, **kwargs):
    return DriftEnv(task, **{**kwargs, "max_steps": 40})


def test_row_generators_draw_each_groups_noise_as_its_own_call(tmp_path):
    policy = load_diffusion_policy(saved_policy(tmp_path))
    groups = [
        [observation(0, 1), observation(1, 1)],
        [observation(0, 2), observation(1, 2)],
        [observation(0, 3)],
    ]
    alone = [policy.act(g, generator=torch.Generator().manual_seed(10 + i)) for i, g in enumerate(groups)]
    row_generators = [(torch.Generator().manual_seed(10 + i), len(g)) for i, g in enumerate(groups)]
    together = policy.act([o for g in groups for o in g], row_generators=row_generators)
    np.testing.assert_allclose(together, np.concatenate(alone), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="cover 2 rows"):
        policy.act([observation(0)] * 3, row_generators=[(torch.Generator(), 2)])


def test_batched_episodes_give_the_panel_of_one_episode_at_a_time(tmp_path):
    """batch_episodes K runs fixed groups in lockstep: per-episode outcomes equal K = 1's, for any
    worker count, and a K > 1 panel is a panel of its own (hash)."""
    policy = saved_policy(tmp_path, mean=0.0, std=1.0)  # wide actions: episodes end at different steps
    strip = lambda r: [{k: v for k, v in e.items() if k != "wall_s"} for e in r["per_episode"]]  # noqa: E731
    run = lambda **kw: evaluate_panel(policy, "duo", 7, 3, make_env=make_drift_env, progress=False, **kw)  # noqa: E731
    one = run()
    assert len({e["length"] for e in one["per_episode"]}) > 1  # the lockstep loop must handle early ends
    for kwargs in ({"batch_episodes": 3}, {"batch_episodes": 3, "workers": 2}, {"batch_episodes": 8}):
        batched = run(**kwargs)
        assert strip(batched) == strip(one), kwargs
        assert (
            batched["config_hash"] != one["config_hash"]
            and batched["batch_episodes"] == kwargs["batch_episodes"]
        )
    assert run(batch_episodes=1)["config_hash"] == one["config_hash"]


def test_a_panel_smaller_than_its_batch_builds_only_the_envs_it_runs(tmp_path):
    """K = 16 for a 3-episode panel builds 3 envs, not 16 (with images each holds a renderer: the
    paper-tiny panels' processes took 2.9 GB before), and its episodes are those of K = 3."""
    policy = saved_policy(tmp_path, mean=0.0, std=1.0)
    strip = lambda r: [{k: v for k, v in e.items() if k != "wall_s"} for e in r["per_episode"]]  # noqa: E731
    built = []

    def make_env(task, **kwargs):
        built.append(task)
        return make_drift_env(task, **kwargs)

    wide = evaluate_panel(policy, "duo", 3, 3, make_env=make_env, progress=False, batch_episodes=16)
    assert len(built) == 3 and wide["batch_episodes"] == 16
    exact = evaluate_panel(policy, "duo", 3, 3, make_env=make_drift_env, progress=False, batch_episodes=3)
    assert strip(wide) == strip(exact)


def test_a_batched_panel_resumes_whole_groups(tmp_path):
    policy = saved_policy(tmp_path)
    panel = make_panel(5, 5, FakeEnv("duo").modes)

    def crashing_env(task, **kwargs):
        return FakeEnv(task, fail_at_seed=panel[3]["seed"], **kwargs)

    out = tmp_path / "eval.json"
    with pytest.raises(RuntimeError, match="simulated crash"):  # group [2, 3] crashes at reset of 3
        evaluate_panel(policy, "duo", 5, 5, out=out, make_env=crashing_env, progress=False, batch_episodes=2)
    journal = tmp_path / ".eval.json.episodes.jsonl"
    assert [json.loads(line)["result"]["index"] for line in journal.read_text().splitlines()] == [0, 1]
    resets = []
    report = evaluate_panel(policy, "duo", 5, 5, out=out, make_env=counting_env(resets), progress=False,
                            batch_episodes=2)  # fmt: skip
    assert report["resumed_episodes"] == 2 and [e["index"] for e in report["per_episode"]] == list(range(5))
    assert sorted(s for s in resets if s is not None) == sorted(panel[i]["seed"] for i in (2, 3, 4))
