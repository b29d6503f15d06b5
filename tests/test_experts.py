"""Scripted experts: one short episode per task, every mode on the slow path."""

import contextlib
import json

import numpy as np
import pytest

import alter.envs as envs
from alter.envs import scene
from alter.experts import make_expert, run_episode
from alter.experts.motion import rotation_error, snap_rotation

# generous bounds around the measured lengths (docs/simulation.md): a slower expert is a regression
MAX_LENGTH = {"place_return": 200, "wipe_return": 260, "place_wipe": 300}


@pytest.mark.parametrize(("task", "mode"), [("place_return", 2), ("wipe_return", 1), ("place_wipe", 3)])
def test_expert_episode_succeeds(task, mode):
    env = envs.make(task)
    try:
        ep = run_episode(env, seed=100 + mode, mode=mode)
        assert ep.success, f"{task} mode {mode} failed after {ep.length} steps"
        # a successful episode reaches every sub-goal and milestone of its task, and no arm of the
        # two-arm task goes to its partner's object
        parts = env.subgoals()
        wrong = {"tray_arm_at_sponge", "sponge_arm_at_bar"}
        assert all(v for k, v in parts.items() if isinstance(v, bool) and k not in wrong), parts
        assert not any(parts.get(k, False) for k in wrong), parts
        env.reset(seed=100 + mode, mode=mode)  # and at reset none of the milestones
        assert not any(v for k, v in env.subgoals().items() if k.endswith(("_lifted", "_cleared"))), task
        assert ep.length <= MAX_LENGTH[task]
        assert ep.dones[-1] and not any(ep.dones[:-1])
        assert ep.rewards[-1] == 1.0 and sum(ep.rewards) == 1.0
        actions = np.array(ep.actions)
        assert actions.shape == (ep.length, 7 * env.n_agents)
        assert np.all(np.abs(actions) <= 1.0)
    finally:
        env.close()


def test_two_arm_expert_coordinates():
    """Robot 1 touches the dirt only once the tray is off it; the tray returns only after the wipe."""
    env = envs.make("place_wipe")
    try:
        env.reset(seed=3, mode=0)
        expert = make_expert(env)
        expert.reset()
        raw = env.env
        wiping_while_covered = 0
        coverage_when_tray_returns = None
        done = False
        flag = envs.observations.STATE_SLICES["return_pad_target"]
        returning, parked, states = [], [], [env.flat_state()]
        while not done:
            obs, done, _ = env.step(expert.act())
            states.append(env.flat_state())
            returning.append(float(obs[0]["state"][flag][0]))
            parked.append(expert.arms[0].phase_name == "hold_tray")
            tray = raw.tray_pos()
            if raw.sponge_pos()[
                2
            ] < scene.TABLE_TOP_Z + scene.WIPE_MAX_HEIGHT and not scene.tray_clear_of_dirt(tray):
                wiping_while_covered += np.count_nonzero(scene.tiles_under_sponge(raw.sponge_pos()))
            if coverage_when_tray_returns is None and expert.arms[0].phase_name == "return_carry_tray":
                coverage_when_tray_returns = raw.coverage()
        assert env.success()
        assert wiping_while_covered == 0
        assert coverage_when_tray_returns >= scene.COVERAGE_SUCCESS
        # the return pad becomes the tray's goal when the tray is first set down on its waiting pad
        first = returning.index(1.0)
        assert all(returning[first:]) and first <= parked.index(True)
        # and replaying the recorded states from reset marks it at the same step
        env.reset(seed=3, mode=0)
        replayed = []
        for flat in states[1:]:
            env.replay_state(flat)
            replayed.append(float(env.observe()[0]["state"][flag][0]))
        assert replayed == returning
    finally:
        env.close()


def test_rotation_helpers():
    assert np.array_equal(snap_rotation(np.diag([1.0, -1.0, -1.0]) + 0.05), np.diag([1.0, -1.0, -1.0]))
    c, s = np.cos(0.3), np.sin(0.3)
    rz = np.array(((c, -s, 0), (s, c, 0), (0, 0, 1)))
    assert np.allclose(rotation_error(rz, np.eye(3)), (0, 0, 0.3))
    assert np.allclose(rotation_error(np.eye(3), np.eye(3)), 0)


@pytest.mark.slow
@pytest.mark.parametrize("task", envs.TASKS)
def test_expert_succeeds_in_every_mode(task):
    env = envs.make(task)
    try:
        results = [
            run_episode(env, seed=1000 + i, mode=i % len(env.modes), record=False)
            for i in range(2 * len(env.modes))
        ]
        failed = [(r.mode_name, r.seed) for r in results if not r.success]
        assert not failed
    finally:
        env.close()


@contextlib.contextmanager
def executed_actions(env):
    """The concatenated actions the env is stepped with while inside the block."""
    executed, step = [], env.step

    def spy(actions):
        executed.append(np.concatenate(actions).copy())
        return step(actions)

    env.step = spy
    try:
        yield executed
    finally:
        env.step = step


def test_action_noise_records_the_experts_action_and_is_reproducible():
    """DART-style demos: the executed actions carry noise, the recorded ones are the expert's own."""
    env = envs.make("place_return")
    try:
        clean = run_episode(env, seed=7, mode=0)
        with executed_actions(env) as executed:
            noisy = run_episode(env, seed=7, mode=0, action_noise=0.1)
        again = run_episode(env, seed=7, mode=0, action_noise=0.1)
        assert clean.success and noisy.success
        # same initial state, so the expert's first action is the same with or without noise
        assert np.array_equal(clean.states[0], noisy.states[0])
        assert np.array_equal(clean.actions[0], noisy.actions[0])
        # what ran was the expert's action plus noise on the six pose dimensions, gripper untouched
        diff = np.array(executed) - np.array(noisy.actions)
        assert np.abs(diff[:, :6]).mean() > 0.02 and np.all(diff[:, 6] == 0)
        assert np.all(np.abs(np.array(executed)) <= 1.0)
        assert not np.array_equal(clean.states[1], noisy.states[1])
        # the noise stream derives from the seed: the same seed gives the same episode
        assert len(noisy.actions) == len(again.actions)
        assert all(np.array_equal(a, b) for a, b in zip(noisy.actions, again.actions, strict=True))
    finally:
        env.close()


def test_precise_noise_scales_the_noise_only_while_placing():
    """`precise_noise` scales the pose noise in the lowering/releasing phases and nowhere else."""
    env = envs.make("place_return")
    expert = make_expert(env)
    act, precise = expert.act, []

    def act_and_note():
        actions = act()
        precise.append(expert.arms[0].precise)
        return actions

    expert.act = act_and_note
    try:
        with executed_actions(env) as executed:
            episode = run_episode(env, seed=7, mode=0, expert=expert, action_noise=0.1, precise_noise=0.0)
        assert episode.success
        diff = np.abs(np.array(executed) - np.array(episode.actions))[:, :6].max(axis=1)
        mask = np.array(precise)
        assert mask.sum() >= 5 and (~mask).sum() >= 50  # lower + release, and the rest
        assert np.all(diff[mask] < 1e-6) and np.all(diff[~mask] > 1e-4)  # records are float32
        names = {p.name for p in expert.arms[0].phases if p.precise}
        assert names == {"lower_tray", "release_tray"}
        # factor 1 is the plain noise, bit for bit (the noise stream does not depend on the factor)
        precise.clear()
        a = run_episode(env, seed=7, mode=0, expert=expert, action_noise=0.1)
        b = run_episode(env, seed=7, mode=0, expert=expert, action_noise=0.1, precise_noise=1.0)
        assert all(np.array_equal(x, y) for x, y in zip(a.actions, b.actions, strict=True))
    finally:
        env.close()


def test_gripper_noise_only_closes_falsely_while_the_expert_holds_open():
    """False closes: executed CLOSE for 2-6 steps where the record says OPEN; never the other way."""
    env = envs.make("place_return")
    try:
        with executed_actions(env) as executed:
            episode = run_episode(env, seed=7, mode=0, gripper_noise=0.1)
        done, recorded = np.array(executed)[:, 6], np.array(episode.actions)[:, 6]
        flipped = done != recorded
        assert flipped.any()
        assert np.all(recorded[flipped] == -1.0) and np.all(done[flipped] == 1.0)
        # runs of false closes last 2-6 steps (a run can be cut short when the expert itself closes)
        edges = np.flatnonzero(np.diff(np.r_[0, flipped.astype(int), 0]))
        runs = edges[1::2] - edges[::2]
        assert runs.max() <= 6
        assert np.allclose(np.array(executed)[:, :6], np.array(episode.actions)[:, :6], atol=1e-6)  # pose
        # p = 0 draws nothing from the gripper stream: the pose-noise episode is unchanged
        a = run_episode(env, seed=7, mode=0, action_noise=0.1)
        b = run_episode(env, seed=7, mode=0, action_noise=0.1, gripper_noise=0.0)
        assert all(np.array_equal(x, y) for x, y in zip(a.actions, b.actions, strict=True))
    finally:
        env.close()


def test_paced_two_arm_demos_show_both_waits(tmp_path, capsys):
    """`alter demos --pace`: the even demo slows the sponge arm (robot 0 parks the tray over dirty tiles
    and holds it), the odd one the tray arm (robot 1 waits with the sponge ready); the attributes and
    the file's summary say so."""
    import h5py

    from alter.cli import main
    from alter.experts.rollout import HOLD_STEPS, PARK_BEFORE_COVERAGE

    out = tmp_path / "collab.hdf5"
    assert main(["demos", "--task", "place_wipe", "--episodes", "2", "--seed", "0", "--pace", "0.2", "0.35",
                 "--out", str(out)]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "robot 0's hold on the pad" in printed and "sponge ready >= 30 steps" in printed
    with h5py.File(out) as f:
        hold, wait = f["data/demo_0"].attrs, f["data/demo_1"].attrs
        assert hold["wiped_at_park"] < PARK_BEFORE_COVERAGE and hold["hold_steps"] >= HOLD_STEPS
        assert hold["wait_steps"] < HOLD_STEPS  # the tray arm was not the slow one
        assert wait["wait_steps"] >= HOLD_STEPS
        assert wait["wiped_at_park"] >= PARK_BEFORE_COVERAGE  # the sponge was ready first and wiped
        stats = json.loads(f.attrs["timing_stats"])
        assert json.loads(f.attrs["pace"]) == [0.2, 0.35]
        assert stats["hold_steps_quartiles"][0] == min(hold["hold_steps"], wait["hold_steps"])
    assert stats["episodes"] == 2 and stats["hold_over_dirt"] == 1 and stats["sponge_wait"] == 1


def test_demo_pace_alternates_the_slow_arm_and_is_reproducible():
    from alter.experts.rollout import demo_pace

    paces = [demo_pace(7, index, 0, (0.2, 0.35)) for index in range(6)]
    assert [set(p) for p in paces] == [{"sponge"}, {"tray"}] * 3  # every nested budget mixes both
    assert all(0.2 <= next(iter(p.values())) <= 0.35 for p in paces)
    assert demo_pace(7, 3, 0, (0.2, 0.35)) == paces[3] != demo_pace(7, 3, 1, (0.2, 0.35))


def test_pace_is_refused_outside_the_two_arm_task(tmp_path, capsys):
    from alter.cli import main

    out = tmp_path / "x.hdf5"
    assert main(["demos", "--task", "wipe_return", "--episodes", "1", "--seed", "0", "--pace", "0.2", "0.3",
                 "--out", str(out)]) == 2  # fmt: skip
    assert "--pace" in capsys.readouterr().err and not out.exists()


def test_wipe_expert_picks_a_lost_sponge_up_again():
    """Knocked out of the fingers mid-wipe, the sponge is lost: without recoveries the expert carries on
    with empty fingers and fails; with one it lets go, picks the sponge up again, wipes and places it."""
    env = envs.make("wipe_return")
    try:
        ends = {}
        for recoveries in (0, 1):
            env.reset(seed=5, mode=0)
            raw = env.env
            expert = make_expert(env)
            expert.set_recoveries(recoveries)
            expert.reset()
            names, done, knocked = [], False, False
            while not done and not expert.done:
                if not knocked and expert.arms[0].phase_name == "wipe1":
                    spot = scene.table_point(scene.SPONGE_SPAWN_OFFSETS[raw.sponge_side], scene.SPONGE_REST_Z)
                    address = raw.sponge_qpos_addr
                    raw.sim.data.qpos[address : address + 7] = np.concatenate([spot, (1.0, 0.0, 0.0, 0.0)])
                    raw.sim.forward()
                    knocked = True
                _, done, _ = env.step(expert.act())
                names.append(expert.arms[0].phase_name)
            ends[recoveries] = (env.success(), expert.recovered, names)
        assert knocked
        assert ends[0][:2] == (False, 0) and "let_go" not in ends[0][2]
        success, recovered, names = ends[1]
        assert success and recovered == 1
        after = names[names.index("let_go") :]
        for phase in ("above_sponge", "grasp_sponge", "wipe0", "wipe3", "lower_sponge"):
            assert phase in after, phase  # picked again, the wipe done again (the loss came mid-wipe), placed
    finally:
        env.close()


def test_recoveries_leave_an_episode_without_a_loss_unchanged(tmp_path, capsys):
    from alter.cli import main

    env = envs.make("wipe_return")
    try:
        plain = run_episode(env, seed=100, mode=1)
        watched = run_episode(env, seed=100, mode=1, recoveries=2)
        assert plain.success and watched.recoveries == 0
        assert all(np.array_equal(a, b) for a, b in zip(plain.actions, watched.actions, strict=True))
        with pytest.raises(ValueError, match="wipe_return only"):
            run_episode(envs.make("place_return"), seed=0, mode=0, recoveries=1)
    finally:
        env.close()
    out = tmp_path / "x.hdf5"
    assert main(["demos", "--task", "place_return", "--episodes", "1", "--seed", "0", "--recoveries", "1",
                 "--out", str(out)]) == 2  # fmt: skip
    assert "--recoveries" in capsys.readouterr().err and not out.exists()


def test_demos_with_recoveries_say_which_demos_recovered(tmp_path, capsys):
    """`alter demos --recoveries N`: the file records N and how many demos used a recovery, each such
    demo its count; without the option neither attribute is written (earlier files stay as they were)."""
    import h5py

    from alter.cli import main

    noisy = ["--action-noise", "0.1", "--noise-correlation", "0.9", "--gripper-noise", "0.03"]
    for recoveries in (0, 2):
        out = tmp_path / f"wipe{recoveries}.hdf5"
        assert main(["demos", "--task", "wipe_return", "--episodes", "3", "--seed", "0", *noisy,
                     "--recoveries", str(recoveries), "--out", str(out)]) == 0  # fmt: skip
        printed = capsys.readouterr().out
        with h5py.File(out) as f:
            per_demo = [int(f[f"data/demo_{k}"].attrs.get("recoveries", 0)) for k in range(3)]
            if recoveries == 0:
                assert "recoveries" not in f.attrs and "recovered_demos" not in f.attrs
                assert per_demo == [0, 0, 0] and "pick a lost sponge" not in printed
            else:
                assert f.attrs["recoveries"] == 2 and f.attrs["recovered_demos"] == sum(
                    n > 0 for n in per_demo
                )
                assert (
                    all(n <= 2 for n in per_demo)
                    and f"{f.attrs['recovered_demos']} of the 3 demos" in printed
                )
