"""The simulated tasks: construction, success predicates, per-agent observations, seeding."""

import numpy as np
import pytest

import alter.envs as envs
from alter.envs import observations as O
from alter.envs import scene
from alter.errors import AlterError


@pytest.fixture(scope="module")
def place_wipe():
    env = envs.make("place_wipe", seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def place_return():
    env = envs.make("place_return", seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def wipe_return():
    env = envs.make("wipe_return", seed=0)
    yield env
    env.close()


# --- construction --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "n_agents", "n_modes"), [("place_return", 1, 4), ("wipe_return", 1, 2), ("place_wipe", 2, 4)]
)
def test_construction_and_observation_shapes(request, name, n_agents, n_modes):
    env = request.getfixturevalue(name)
    assert env.n_agents == n_agents and len(env.modes) == n_modes
    assert env.max_steps == scene.EPISODE_CAP
    obs = env.reset(seed=1, mode=0)
    assert len(obs) == n_agents
    for o in obs:
        assert set(o) == {"state", "proprio"}
        assert o["state"].shape == (O.STATE_DIM,) and o["state"].dtype == np.float32
        assert o["proprio"].shape == (O.PROPRIO_DIM,) and o["proprio"].dtype == np.float32
    obs, done, info = env.step([np.zeros(7)] * n_agents)
    assert not done and info["t"] == 1 and set(info) >= {"success", "reward", "coverage"}


def test_bad_arguments_raise():
    with pytest.raises(AlterError, match="unknown task"):
        envs.make("stack")
    with pytest.raises(AlterError, match="unknown robot"):
        envs.make("place_return", robot="Panda")
    with pytest.raises(AlterError, match="obs"):
        envs.make("place_return", obs=("depth",))


def test_bases_cameras_and_geometry_follow_the_spec(place_wipe):
    raw = place_wipe.env
    m, d = raw.sim.model, raw.sim.data
    for agent, (robot, slot) in enumerate(zip(raw.robots, raw.SLOTS, strict=True)):
        body = m.body_name2id(robot.robot_model.root_body)
        assert np.allclose(d.body_xpos[body], scene.BASE_POS[slot], atol=1e-9)
        assert np.allclose(d.body_xmat[body].reshape(3, 3), raw.base_rot[agent], atol=1e-9)
        cam = m.camera_name2id(place_wipe.cameras[agent])
        expected = scene.BASE_POS[slot] + raw.base_rot[agent] @ np.array(scene.SHOULDER_OFFSET)
        assert np.allclose(d.cam_xpos[cam], expected, atol=1e-9)
        # the camera looks at the table centre (+2.5 cm): its -z axis points there
        view = -d.cam_xmat[cam].reshape(3, 3)[:, 2]
        to_target = scene.SHOULDER_TARGET - d.cam_xpos[cam]
        assert np.allclose(view, to_target / np.linalg.norm(to_target), atol=1e-6)
        assert m.cam_fovy[cam] == pytest.approx(scene.SHOULDER_FOVY)
    assert scene.BASE_POS[0][1] == pytest.approx(-0.835) and scene.BASE_POS[1][1] == pytest.approx(0.835)
    assert m.geom_size[m.geom_name2id("table_collision")] == pytest.approx(
        np.array(scene.TABLE_FULL_SIZE) / 2
    )
    # tray mass: 500 kg/m^3 over the base box, two posts and the bar
    tray_mass = m.body_subtreemass[raw.tray_body_id]
    assert 0.2 < tray_mass < 0.25
    assert m.body_subtreemass[raw.sponge_body_id] == pytest.approx(100 * 0.06 * 0.1 * 0.06, rel=1e-6)


def test_initial_state_randomisation_within_spec(place_wipe, place_return):
    for seed in range(6):
        place_wipe.reset(seed=seed, mode=seed % 4)
        raw = place_wipe.env
        assert np.all(np.abs(raw.tray_pos()[:2]) <= scene.TRAY_SPAWN_JITTER + 1e-9)
        spawn = np.array(scene.SPONGE_SPAWN_OFFSETS[raw.sponge_side])
        assert np.all(np.abs(raw.sponge_pos()[:2] - spawn) <= scene.SPONGE_SPAWN_JITTER + 1e-9)
        assert raw.coverage() == 0.0
    place_return.reset(seed=3, mode="backward_pad1")
    pad = np.array(scene.DEST_PAD_OFFSETS[1])
    assert np.all(np.abs(place_return.env.tray_pos()[:2] - pad) <= scene.TRAY_SPAWN_JITTER + 1e-9)


# --- success predicates on constructed states ---------------------------------------------------
RETURN = scene.table_point(scene.RETURN_PAD_OFFSET, scene.TRAY_REST_Z)


def _wiped(n):
    mask = np.zeros(scene.N_TILES, dtype=bool)
    mask[:n] = True
    return mask


def _sponge_on_pad(side, dx=0.0, dy=0.0):
    return scene.table_point(scene.SPONGE_PAD_OFFSETS[side], scene.SPONGE_REST_Z) + np.array((dx, dy, 0.0))


@pytest.mark.parametrize(("off", "ok"), [(0.014, True), (0.016, False)])
def test_tray_return_tolerance_is_1_5_cm(off, ok):
    for axis in (0, 1):
        tray = RETURN.copy()
        tray[axis] += off
        assert scene.two_arm_success(tray, _sponge_on_pad(0), _wiped(40), 0) is ok
        assert scene.place_success(tray, mode=2) is ok


@pytest.mark.parametrize(("n", "ok"), [(23, False), (24, True)])
def test_coverage_threshold_is_24_of_40_tiles(n, ok):
    assert scene.two_arm_success(RETURN, _sponge_on_pad(1), _wiped(n), 1) is ok
    assert scene.wipe_success(_sponge_on_pad(1), _wiped(n), 1) is ok


@pytest.mark.parametrize(
    ("dx", "dy", "ok"), [(0.079, 0.0, True), (0.081, 0.0, False), (0.0, 0.059, True), (0.0, 0.061, False)]
)
def test_sponge_tolerance_is_8_by_6_cm(dx, dy, ok):
    for side in (0, 1):
        assert scene.two_arm_success(RETURN, _sponge_on_pad(side, dx, dy), _wiped(40), side) is ok
        assert scene.wipe_success(_sponge_on_pad(side, -dx, -dy), _wiped(40), side) is ok


@pytest.mark.parametrize(
    ("tray_off", "sponge_dx", "tiles", "side"),
    [(0.0, 0.0, 40, 0), (0.016, 0.0, 40, 1), (0.0, 0.081, 40, 0), (0.0, 0.0, 23, 1), (0.05, 0.09, 10, 0)],
)
def test_subgoals_split_the_success_criteria(tray_off, sponge_dx, tiles, side):
    """Each task's success is exactly the AND of its boolean sub-goals; distances are in cm."""
    tray = RETURN + np.array((tray_off, 0.0, 0.0))
    sponge, wiped = _sponge_on_pad(side, sponge_dx), _wiped(tiles)
    two = scene.two_arm_subgoals(tray, sponge, wiped, side)
    assert two["tray_home"] is (tray_off < 0.015) and two["sponge_home"] is (sponge_dx < 0.08)
    assert two["wiped"] is (tiles >= 24) and two["coverage"] == tiles / 40
    assert two["tray_error_cm"] == pytest.approx(100 * tray_off)
    assert (two["tray_home"] and two["sponge_home"] and two["wiped"]) is scene.two_arm_success(
        tray, sponge, wiped, side
    )
    wipe = scene.wipe_subgoals(sponge, wiped, side)
    assert (wipe["wiped"] and wipe["sponge_home"]) is scene.wipe_success(sponge, wiped, side)
    for mode in range(4):
        place = scene.place_subgoals(tray, mode)
        assert place["tray_home"] is scene.place_success(tray, mode)
    assert scene.place_subgoals(tray, 2)["tray_error_cm"] == pytest.approx(100 * tray_off)


def test_env_subgoals_follow_the_live_state(place_wipe, place_return, wipe_return):
    from alter.data.layout import SUBGOALS

    for env in (place_wipe, place_return, wipe_return):  # the names PANEL_VERSION stands for
        env.reset(seed=3, mode=0)
        assert tuple(sorted(env.subgoals())) == SUBGOALS[env.task], env.task
    place_wipe.reset(seed=3, mode=0)
    parts = place_wipe.subgoals()
    assert not parts["wiped"] and parts["coverage"] == 0.0  # nothing wiped yet
    assert not place_wipe.success()
    # the tray starts on the marker it returns to: it is not "home" before it has left the dirt
    # (the raw scene says it is where it belongs)
    raw = place_wipe.env.subgoals()
    assert raw["tray_home"] and not parts["tray_home"]
    assert not raw["sponge_home"]  # the sponge spawns across from its pad
    # a sponge on its pad counts only once it was lifted (not pushed there); the scene's own answer
    # stands in for a sponge slid onto the pad
    for env in (place_wipe, wipe_return):
        env.reset(seed=3, mode=0)
        scene_parts = env.env.subgoals
        env.env.subgoals = lambda scene_parts=scene_parts: {**scene_parts(), "sponge_home": True}
        try:
            assert not env.subgoals()["sponge_home"], env.task
            env._reached["sponge_lifted"] = True
            assert env.subgoals()["sponge_home"], env.task
        finally:
            del env.env.subgoals


def test_objects_must_rest_on_the_table_and_the_right_pad():
    lifted = RETURN + np.array((0.0, 0.0, 0.02))
    assert not scene.two_arm_success(lifted, _sponge_on_pad(0), _wiped(40), 0)
    assert not scene.two_arm_success(RETURN, _sponge_on_pad(0), _wiped(40), 1)  # the other side's pad
    for mode, offset in enumerate(scene.DEST_PAD_OFFSETS):
        on_pad = scene.table_point(offset, scene.TRAY_REST_Z) + np.array((0.059, -0.059, 0.0))
        assert scene.place_success(on_pad, mode)
        assert not scene.place_success(on_pad + np.array((0.002, 0.0, 0.0)), mode)
        assert not scene.place_success(on_pad, 1 - mode)
        assert not scene.place_success(on_pad, mode + 2)  # backward modes want the return pad


def test_wipe_footprint():
    centre = np.array((0.0, 0.0, scene.SPONGE_REST_Z))
    # 3 columns (|dx| < 3.5 cm) x 6 rows (|dy| < 5.5 cm) under a sponge at the patch centre
    assert np.count_nonzero(scene.tiles_under_sponge(centre)) == 18
    high = centre + np.array((0.0, 0.0, scene.WIPE_MAX_HEIGHT - scene.SPONGE_HALF[2] + 0.001))
    assert np.count_nonzero(scene.tiles_under_sponge(high)) == 0
    assert np.count_nonzero(scene.tiles_under_sponge(centre + np.array((0.5, 0.0, 0.0)))) == 0
    assert scene.TILE_CENTRES.shape == (40, 2)
    assert np.allclose(scene.TILE_CENTRES.mean(axis=0), 0.0)


def test_live_wipe_marks_tiles_and_hides_them(wipe_return):
    wipe_return.reset(seed=0, mode=0)
    raw = wipe_return.env
    qpos = raw.sim.data.qpos
    qpos[raw.sponge_qpos_addr : raw.sponge_qpos_addr + 3] = (0.0, 0.0, scene.SPONGE_REST_Z)
    raw.sim.forward()
    raw.update_wipe()
    assert np.count_nonzero(raw.wiped) == 18
    alpha = raw.sim.model.geom_rgba[raw.tile_geom_ids, 3]
    assert np.all(alpha[raw.wiped] == 0.0) and np.all(alpha[~raw.wiped] == 1.0)
    state = wipe_return.observe()[0]["state"]
    assert state[O.STATE_SLICES["dirt_mask"]].sum() == 22
    wipe_return.reset(seed=0, mode=0)
    assert raw.coverage() == 0.0 and np.all(raw.sim.model.geom_rgba[raw.tile_geom_ids, 3] == 1.0)


# --- observations ----------------------------------------------------------------------------------
def test_state_is_in_the_agents_own_base_frame(place_wipe):
    obs = place_wipe.reset(seed=2, mode=3)
    raw = place_wipe.env
    for agent in range(2):
        s = obs[agent]["state"]
        expected = raw.base_rot[agent].T @ (raw.tray_pos() - raw.base_pos[agent])
        assert np.allclose(s[O.STATE_SLICES["tray_pos"]], expected, atol=1e-6)
        # the table centre lies straight ahead of both robots, 0.835 m away, below the base
        dirt = s[O.STATE_SLICES["dirt_pos"]]
        assert np.allclose(dirt, (scene.BASE_DISTANCE, 0.0, scene.TABLE_TOP_Z - scene.BASE_Z), atol=1e-6)
        assert s[O.STATE_SLICES["dest_pad1_target"]] == 1.0 and s[O.STATE_SLICES["dest_pad0_target"]] == 0.0
    # mirrored robots see mirrored scenes: the tray's x (forward) distance sums to 2 x 0.835
    t0 = obs[0]["state"][O.STATE_SLICES["tray_pos"]]
    t1 = obs[1]["state"][O.STATE_SLICES["tray_pos"]]
    assert t0[0] + t1[0] == pytest.approx(2 * scene.BASE_DISTANCE, abs=1e-6)


def test_the_state_and_the_pad_colours_name_the_trays_goal(place_return, place_wipe):
    """Forward and backward place-return look alike once the tray is held (at the centre: just lifted
    or about to be set down?), so the goal is marked: the target pad, or the return pad when returning."""
    from alter.envs import models

    def flags(state):
        return [float(state[O.STATE_SLICES[k]][0]) for k in ("dest_pad0_target", "dest_pad1_target", "return_pad_target")]  # fmt: skip

    def green(env):
        rgba = env.env.sim.model.geom_rgba[env.env.dest_pad_geom_ids]
        return [bool(np.allclose(c, models.TARGET_PAD_RGBA)) for c in rgba]

    expected = {"forward_pad0": [1, 0, 0], "forward_pad1": [0, 1, 0], "backward_pad0": [0, 0, 1], "backward_pad1": [0, 0, 1]}  # fmt: skip
    for mode, want in expected.items():
        state = place_return.reset(seed=3, mode=mode)[0]["state"]
        assert flags(state) == want, mode
        assert green(place_return) == [bool(w) for w in want[:2]], mode  # nothing green when returning
    for mode in range(4):  # the two-arm task: robot 0 takes the tray to its waiting pad first
        states = [o["state"] for o in place_wipe.reset(seed=3, mode=mode)]
        pad = mode // 2
        assert flags(states[0]) == flags(states[1]) == [float(pad == 0), float(pad == 1), 0.0]
        assert green(place_wipe) == [pad == 0, pad == 1]
    # once the tray rests on its waiting pad the goal is the return pad, and stays so when it is lifted
    raw = place_wipe.env
    place_wipe.reset(seed=3, mode=2)
    qpos = raw.sim.data.qpos[raw.tray_qpos_addr : raw.tray_qpos_addr + 3]
    qpos[:] = scene.table_point(scene.DEST_PAD_OFFSETS[1], scene.TRAY_REST_Z) - raw.tray.base_offset
    raw.sim.forward()
    raw.update_tray_goal()
    assert flags(place_wipe.observe()[0]["state"]) == [0.0, 0.0, 1.0] and green(place_wipe) == [False, False]
    qpos[2] += 0.1
    raw.sim.forward()
    raw.update_tray_goal()
    assert flags(place_wipe.observe()[0]["state"]) == [0.0, 0.0, 1.0]
    place_wipe.reset(seed=3, mode=2)  # and a reset starts the episode over
    assert flags(place_wipe.observe()[0]["state"]) == [0.0, 1.0, 0.0] and green(place_wipe) == [False, True]


def test_partner_joints_do_not_change_an_agents_state(place_wipe):
    raw = place_wipe.env
    for partner in (1, 0):
        place_wipe.reset(seed=4, mode=1)
        before = [o["state"].copy() for o in place_wipe.observe()]
        proprio = [o["proprio"].copy() for o in place_wipe.observe()]
        idx = raw.robots[partner]._ref_joint_pos_indexes
        raw.sim.data.qpos[idx] += np.linspace(0.3, -0.3, len(idx))
        raw.sim.forward()
        me = 1 - partner
        after = place_wipe.observe()
        assert np.array_equal(after[me]["state"], before[me])
        assert np.array_equal(after[me]["proprio"], proprio[me])
        assert not np.array_equal(after[partner]["proprio"], proprio[partner])


def test_absent_objects_are_encoded_identically(place_return, wipe_return, place_wipe):
    s_place = place_return.reset(seed=0, mode=0)[0]["state"]
    s_wipe = wipe_return.reset(seed=0, mode=0)[0]["state"]
    s_two = [o["state"] for o in place_wipe.reset(seed=0, mode=0)]
    sponge_fields = [
        "sponge_present",
        "sponge_pos",
        "sponge_quat",
        "sponge_pad_present",
        "sponge_pad_pos",
        "dirt_present",
        "dirt_pos",
        "dirt_mask",
    ]
    tray_fields = ["tray_present", "tray_pos", "tray_quat", "return_pad_present", "return_pad_pos"] + [
        f"dest_pad{i}_{k}" for i in range(2) for k in ("present", "target", "pos")
    ]
    for name in sponge_fields:
        assert not s_place[O.STATE_SLICES[name]].any()
        assert s_two[0][O.STATE_SLICES[name]].any()
    for name in tray_fields:
        assert not s_wipe[O.STATE_SLICES[name]].any()
    assert s_place.shape == s_wipe.shape == s_two[1].shape


def test_hiding_the_partners_objects_reads_as_the_source_scene(place_return, wipe_return, place_wipe):
    """The tray and sponge groups split the state; a source scene fills only its own group, and hiding
    a two-arm agent's partner objects zeroes exactly the other group."""
    names = [name for name, _ in O.STATE_FIELDS]
    assert sorted(O.TRAY_FIELDS + O.SPONGE_FIELDS) == sorted(names)
    assert not set(O.TRAY_FIELDS) & set(O.SPONGE_FIELDS)
    filled = lambda state: {n for n in names if state[O.STATE_SLICES[n]].any()}  # noqa: E731
    for mode in range(len(place_return.modes)):
        assert filled(place_return.reset(seed=mode, mode=mode)[0]["state"]) <= set(O.TRAY_FIELDS)
    assert filled(wipe_return.reset(seed=0, mode=0)[0]["state"]) <= set(O.SPONGE_FIELDS)
    two = [o["state"] for o in place_wipe.reset(seed=3, mode=1)]
    for agent, own in ((0, O.TRAY_FIELDS), (1, O.SPONGE_FIELDS)):
        hidden = O.hide_partner_objects(two[agent], agent)
        assert filled(two[agent]) - set(own)  # the partner's objects are in view ...
        assert filled(hidden) <= set(own)  # ... and hidden, while the agent's own fields are untouched
        for name in own:
            np.testing.assert_array_equal(hidden[O.STATE_SLICES[name]], two[agent][O.STATE_SLICES[name]])
    batch = O.hide_partner_objects(np.stack(two), 1)  # works on a batch of rows, never in place
    assert filled(batch[0]) <= set(O.SPONGE_FIELDS) and filled(two[0]) - set(O.SPONGE_FIELDS)
    with pytest.raises(ValueError, match="agent 2"):
        O.hide_partner_objects(two[0], 2)


def test_actions_are_in_each_robots_base_frame(place_wipe):
    place_wipe.reset(seed=0, mode=0)
    raw = place_wipe.env
    start = [raw.eef_pos(i) for i in range(2)]
    forward = np.array((1.0, 0, 0, 0, 0, 0, -1.0))
    for _ in range(5):
        place_wipe.step([forward, forward])
    moved = [raw.eef_pos(i) - start[i] for i in range(2)]
    assert moved[0][1] > 0.03 and moved[1][1] < -0.03  # both moved toward the table centre
    assert abs(moved[0][0]) < 0.01 and abs(moved[1][0]) < 0.01


def test_rgb_observation(place_return):
    env = envs.make("place_return", obs=("state", "rgb"), image_size=48)
    try:
        obs = env.reset(seed=0, mode=0)
        img = obs[0]["rgb"]
        assert img.shape == (48, 48, 3) and img.dtype == np.uint8 and img.std() > 5
    finally:
        env.close()


@pytest.mark.parametrize("lowpoly", [True, False])
def test_hiding_the_partners_objects_from_a_camera(lowpoly):
    """`render(hide=partner_geoms(agent))`: each two-arm agent's camera without its partner's objects
    (robot 0: sponge, sponge pad, dirt; robot 1: tray and its pads), at the same state; the next frame
    and the live model's colours are as before, and a single-arm scene has no partner."""
    import mujoco

    env = envs.make("place_wipe", obs=("state", "rgb"), image_size=48, lowpoly=lowpoly)
    try:
        obs = env.reset(seed=3, mode=1)
        model = env.env.sim.model._model
        colours = model.geom_rgba.copy()
        named = lambda ids: {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in ids}  # noqa: E731
        expected = {
            0: {"sponge_pad", "sponge_g0_vis", *(f"dirt_tile{i}" for i in range(scene.N_TILES))},
            1: {"dest_pad0", "dest_pad1", "return_pad", "tray_base_vis", "tray_bar_vis"},
        }
        for agent in (0, 1):
            ids = env.partner_geoms(agent)
            assert expected[agent] <= named(ids)
            assert not any(name.startswith(("robot", "gripper", "table")) for name in named(ids))
            camera = env.cameras[agent]
            hidden = env.render(camera, hide=ids)
            assert hidden.shape == obs[agent]["rgb"].shape and (hidden != obs[agent]["rgb"]).any()
            np.testing.assert_array_equal(env.render(camera), obs[agent]["rgb"])  # nothing stays hidden
        np.testing.assert_array_equal(model.geom_rgba, colours)
    finally:
        env.close()
    single = envs.make("place_return")
    try:
        with pytest.raises(ValueError, match="two-arm"):
            single.partner_geoms(0)
    finally:
        single.close()


# --- seeding -----------------------------------------------------------------------------------------
def _random_rollout(env, seed, mode, steps=15):
    actions = np.random.default_rng(123).uniform(-1, 1, size=(steps, env.n_agents, 7))
    env.reset(seed=seed, mode=mode)
    states = [env.flat_state()]
    for a in actions:
        env.step(list(a))
        states.append(env.flat_state())
    return np.array(states)


def test_same_seed_same_trajectory(place_wipe):
    a = _random_rollout(place_wipe, seed=7, mode=2)
    _random_rollout(place_wipe, seed=8, mode=1)  # an episode in between must not matter
    b = _random_rollout(place_wipe, seed=7, mode=2)
    assert np.array_equal(a, b)
    c = _random_rollout(place_wipe, seed=9, mode=2)
    assert not np.array_equal(a[0], c[0])


def test_fast_control_matches_robosuites_controller(place_wipe):
    """alter.envs.control.ArmTorques reproduces FixedBaseRobot.control up to float rounding."""
    raw = place_wipe.env
    try:
        raw.fast_control = False
        reference = _random_rollout(place_wipe, seed=5, mode=3, steps=12)
        raw.fast_control = True
        fast = _random_rollout(place_wipe, seed=5, mode=3, steps=12)
    finally:
        raw.fast_control = True
    assert np.abs(fast - reference).max() < 1e-9
    assert np.abs(fast[-1] - fast[0]).max() > 0.1  # the arms did move


def test_one_compiled_call_per_arm_substep_matches_the_python_path(place_wipe, monkeypatch):
    """ArmTorques.apply (one numba call: OSC law, clip, ctrl writes) == apply_reference."""
    from alter.envs.control import ArmTorques

    monkeypatch.setattr(place_wipe.env, "compiled_substeps", False)  # the loop that calls apply
    compiled = _random_rollout(place_wipe, seed=5, mode=1, steps=12)
    monkeypatch.setattr(ArmTorques, "apply", ArmTorques.apply_reference)
    reference = _random_rollout(place_wipe, seed=5, mode=1, steps=12)
    assert np.abs(compiled - reference).max() < 1e-12
    assert np.abs(compiled[-1] - compiled[0]).max() > 0.1


def _substep_trace(env, compiled: bool, steps: int = 40) -> np.ndarray:
    """Per env step: the full physics state, the controls, every arm's Jacobian buffers and what the
    first substep leaves in robosuite's controllers (goal, gripper command and state), with the
    substeps in one compiled call or in TaskEnv.step's Python loop."""
    raw = env.env
    raw.compiled_substeps = compiled
    try:
        rng = np.random.default_rng(3)
        env.reset(seed=21, mode=1)
        rows = []
        for t in range(steps):
            a = rng.uniform(-1, 1, size=(env.n_agents, 7))
            a[:, 6] = 1.0 if t % 16 < 8 else -1.0  # close, then open: gripper contacts
            env.step(list(a))
            data = raw.sim.data
            arms = [
                np.concatenate([
                    np.ravel(x) for x in (arm._jacp, arm._jacr, arm._cjacp, arm._cjacr, arm.osc.goal_pos,
                                          arm.osc.goal_ori, arm.grip_controller.goal_qvel, arm.grip_ctrl,
                                          arm.gripper.current_action)
                ])
                for arm in raw._arms
            ]  # fmt: skip
            rows.append(
                np.concatenate([data.qpos, data.qvel, data.qacc, data.ctrl, data.time * np.ones(1), *arms])
            )
        return np.array(rows)
    finally:
        raw.compiled_substeps = True


@pytest.mark.parametrize("task", ["place_wipe", "place_return"])
def test_compiled_substeps_are_the_python_loop_to_the_bit(task, request, monkeypatch):
    """ArmGroup.control_step (mj_step1, mj_fullM, the Jacobians, the goal and OSC kernels, mj_step2
    through MuJoCo's C API in one compiled call; later_substeps on the first step after a reset,
    where robosuite's goal code runs) leaves exactly the numbers of the per-substep Python loop."""
    from alter.envs.control import ArmGroup

    env = request.getfixturevalue(task)
    assert env.env._arm_group is not None and env.env._arm_group.fast_goal  # the compiled path is taken
    taken = []
    control_step = ArmGroup.control_step

    def counted(self, *args):
        taken.append(control_step(self, *args))
        return taken[-1]

    monkeypatch.setattr(ArmGroup, "control_step", counted)
    compiled = _substep_trace(env, compiled=True)
    python = _substep_trace(env, compiled=False)
    assert taken == [False] + [True] * 39  # robosuite's goal code only on the first step after reset
    assert np.array_equal(compiled, python)
    assert np.abs(compiled[-1] - compiled[0]).max() > 0.1  # the arms did move


def test_arms_that_cannot_be_stacked_keep_the_python_loop():
    from types import SimpleNamespace

    from alter.envs.control import ArmGroup

    def arm(joints):
        return SimpleNamespace(
            qvel_index=np.arange(joints),
            qpos_index=np.arange(joints),
            grip_act=np.arange(1),
            _jacp=np.zeros((3, 20)),
        )

    assert ArmGroup.of([arm(7), arm(6)]) is None
    assert ArmGroup.of([]) is None


def test_without_the_mujoco_library_file_the_env_keeps_the_python_loop(monkeypatch):
    from alter.envs import control

    env = envs.make("wipe_return", seed=0)
    try:
        assert env.env._arm_group is not None
        monkeypatch.setattr(control, "MUJOCO_FUNCTIONS", None)
        env.reset(seed=1)  # the arms are rebuilt at every reset
        assert env.env._arm_group is None
        env.step([np.zeros(7)])  # and the step runs
    finally:
        env.close()


def test_mode_from_seed_and_explicit_mode_agree(place_return):
    place_return.reset(seed=11)
    mode = place_return.mode
    implicit = place_return.flat_state()
    place_return.reset(seed=11, mode=mode)
    assert np.array_equal(implicit, place_return.flat_state())
    place_return.reset(seed=11, mode=place_return.modes[mode])
    assert np.array_equal(implicit, place_return.flat_state())
    with pytest.raises(AlterError):
        place_return.reset(seed=0, mode="sideways")
    with pytest.raises(AlterError):
        place_return.reset(seed=0, mode=4)


def test_episode_cap():
    env = envs.make("wipe_return", max_steps=3)
    try:
        env.reset(seed=0)
        dones = [env.step([np.zeros(7)])[1] for _ in range(3)]
        assert dones == [False, False, True]
    finally:
        env.close()


def test_sim_schema_defaults_match_the_code():
    import inspect
    from pathlib import Path

    import jsonschema
    import yaml

    schema = yaml.safe_load(
        (Path(__file__).resolve().parents[1] / "workflow/schemas/sim.schema.yaml").read_text()
    )
    jsonschema.Draft202012Validator.check_schema(schema)
    sim = schema["$defs"]["sim"]["properties"]
    defaults = inspect.signature(envs.make).parameters
    assert sim["robot"]["default"] == defaults["robot"].default == scene.ROBOTS[0]
    assert sim["control_freq"]["default"] == defaults["control_freq"].default == scene.CONTROL_FREQ
    assert sim["image_size"]["default"] == defaults["image_size"].default == scene.IMAGE_SIZE
    assert set(sim["max_steps"]["properties"]) == set(envs.TASKS)
    assert set(schema["$defs"]["demos"]["properties"]["source_episodes"]["properties"]) == {
        "place_return",
        "wipe_return",
    }


def test_first_substep_goal_and_torques_match_robosuites_set_goal(place_wipe, monkeypatch):
    """ArmTorques.policy_substep (own goal, gripper command, one compiled call) gives robosuite's
    goal_pos, goal_ori and ctrl on the same state, actions outside [-1, 1] (clipped) included."""
    from alter.envs.control import ArmTorques

    fast_path = ArmTorques.policy_substep
    compared = []

    def both(self, action, mass_matrix, ctrl):
        if not (self.fast_goal and self.osc.new_update):  # robosuite's cached kinematics: its own code
            compared.append(False)
            return ArmTorques.policy_substep_reference(self, action, mass_matrix, ctrl)
        grip_state = np.array(self.gripper.current_action)
        ref_ctrl = np.array(ctrl)
        ArmTorques.policy_substep_reference(self, action, mass_matrix, ref_ctrl)
        ref = (np.array(self.osc.goal_pos), np.array(self.osc.goal_ori), ref_ctrl, self._grip_ctrl.copy())
        self.gripper.current_action = grip_state
        fast_path(self, action, mass_matrix, ctrl)
        got = (self.osc.goal_pos, self.osc.goal_ori, ctrl, self._grip_ctrl)
        for a, b in zip(ref, got, strict=True):
            assert np.abs(np.asarray(a) - np.asarray(b)).max() < 1e-9
        compared.append(True)

    monkeypatch.setattr(ArmTorques, "policy_substep", both)
    raw = place_wipe.env
    monkeypatch.setattr(raw, "compiled_substeps", False)  # the loop that calls policy_substep
    rng = np.random.default_rng(4)
    place_wipe.reset(seed=11, mode=0)
    grips = []
    for t in range(30):
        a = rng.uniform(-2.5, 2.5, size=(2, 7))
        a[:, 6] = 1.0 if t % 10 < 5 else -1.0  # close, then open
        if t % 7 == 3:
            a[:, :6] = 0.0  # the zero-rotation case
        raw.step(a.reshape(-1))
        grips.append([arm.grip_ctrl.copy() for arm in raw._arms])
    assert compared.count(True) == 2 * 29  # robosuite's code alone only on the first step after reset
    grips = np.array(grips)
    assert np.ptp(grips) > 0.01  # the gripper commands did change


def test_importing_the_envs_prints_nothing_but_keeps_robosuites_other_warnings():
    """robosuite's five start-up warnings (files and packages we do not use) are dropped, so a CLI
    error stays one line; any other robosuite warning still reaches stderr."""
    import subprocess
    import sys

    code = "import logging, alter.envs; logging.getLogger('robosuite_logs').warning('kept')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout == "" and done.stderr.strip().splitlines() == ["[robosuite WARNING] kept (<string>:1)"]


def test_partner_reaches_name_the_arm_at_the_other_arms_object():
    """An arm counts as at its partner's object when its finger pads are within 3 cm of that object's
    grasp point: robot 0 at the sponge's upper half, robot 1 at the tray's bar."""
    tray, sponge = RETURN.copy(), _sponge_on_pad(0)
    far = np.array((0.0, 0.0, 2.0))
    assert scene.partner_reaches(tray, sponge, [far, far]) == {
        "tray_arm_at_sponge": False, "sponge_arm_at_bar": False
    }  # fmt: skip
    bar, grip = scene.bar_point(tray), scene.sponge_grasp_point(sponge)
    assert bar[2] == pytest.approx(scene.TRAY_BAR_Z) and grip[2] > sponge[2]
    near = scene.REACHED - 1e-3
    parts = scene.partner_reaches(tray, sponge, [grip + np.array((near, 0, 0)), bar + np.array((0, 0, near))])
    assert parts == {"tray_arm_at_sponge": True, "sponge_arm_at_bar": True}
    # an arm at its own object is not at its partner's
    assert scene.partner_reaches(tray, sponge, [bar, grip]) == {
        "tray_arm_at_sponge": False, "sponge_arm_at_bar": False
    }  # fmt: skip


def test_partner_reaches_are_two_arm_milestones(place_wipe, place_return, wipe_return):
    """The two-arm env ORs them over the episode with the other milestones; a source env has none."""
    place_wipe.reset(seed=3, mode=0)
    assert not place_wipe.subgoals()["sponge_arm_at_bar"]  # both arms start at home
    place_wipe._reached["sponge_arm_at_bar"] = True
    place_wipe.step([np.zeros(7), np.zeros(7)])
    assert place_wipe.subgoals()["sponge_arm_at_bar"]  # kept once reached
    for env in (place_return, wipe_return):
        env.reset(seed=3, mode=0)
        assert "sponge_arm_at_bar" not in env.subgoals() and "tray_arm_at_sponge" not in env.subgoals()


def test_the_step_breakdown_times_each_part_on_the_recorded_states():
    """`alter bench sim`'s step_parts_ms: physics, mass matrix and arm controllers of the Python
    substep loop, each under its own clock in the step loop's order on the states of the timed steps;
    the env's own (compiled) substep loop on the same states; the rest from the measured step time
    (no timing asserted)."""
    from alter.envs.bench import _step_parts_ms, _timed_steps

    env = envs.make("place_wipe", seed=0)
    try:
        states = []
        rate = _timed_steps(env, 6, record=states)
        env.reset(seed=1)  # the controllers are rebuilt: the breakdown must not rely on the timed steps'
        parts = _step_parts_ms(env, states, rate)
        env.env.compiled_substeps = False
        python = _step_parts_ms(env, states, rate)
    finally:
        env.close()
    names = {"physics", "mass_matrix", "arm_controllers", "substep_loop", "step", "rest"}
    assert len(states) == 6 and set(parts) == set(python) == names
    assert all(parts[k] > 0 for k in ("physics", "mass_matrix", "arm_controllers", "substep_loop"))
    assert parts["step"] == pytest.approx(1e3 / rate)
    assert parts["rest"] == pytest.approx(parts["step"] - parts["substep_loop"])
    # without the compiled call the env's loop is the Python one: its parts' sum
    assert python["substep_loop"] == pytest.approx(
        python["physics"] + python["mass_matrix"] + python["arm_controllers"]
    )


def test_the_sim_bench_takes_each_figure_as_the_median_of_its_rounds(monkeypatch):
    """`alter bench sim` warms the step loop up untimed, then measures the loop, its physics bound on
    the same states (block by block, right after each block ran) and the step's parts in rounds:
    each figure the median over the rounds, the fraction the median of each round's own ratio."""
    from alter.envs import bench

    rates, bounds, calls, bounded = iter([300.0, 200.0, 400.0]), iter([600.0, 500.0, 400.0]), [], []
    bound_now = [None]

    def timed(env, steps, record=None, every=None, **kwargs):
        calls.append((steps, record is not None))
        if record is None:
            return 1.0
        bound_now[0] = next(bounds)
        for step in range(steps):
            record.append((len(calls), step))
            if len(record) % every[0] == 0:
                every[1](record[-every[0] :])
        return next(rates)

    def physics_bound(env, states):
        bounded.append(list(states))
        return bound_now[0]

    monkeypatch.setattr(bench, "BOUND_BLOCK", 3)
    monkeypatch.setattr(bench, "_timed_steps", timed)
    monkeypatch.setattr(bench, "_physics_bound", physics_bound)
    monkeypatch.setattr(bench, "_step_parts_ms", lambda env, states, rate: {"step": 1e3 / rate})
    out = bench._step_rounds(None, 7, rounds=3)
    assert calls == [(bench.WARMUP_STEPS, False)] + [(7, True)] * 3  # the warm-up is not recorded
    # every recorded state bounded once, in blocks of 3 and the rest of each round
    assert [len(b) for b in bounded] == [3, 3, 1] * 3
    assert [s for b in bounded for s in b] == [(r, step) for r in (2, 3, 4) for step in range(7)]
    assert out["steps_per_s"] == 300.0 and out["physics_bound_steps_per_s"] == pytest.approx(500.0)
    assert out["physics_bound_fraction"] == pytest.approx(0.5)  # median of 0.5, 0.4, 1.0
    assert out["step_parts_ms"] == {"step": pytest.approx(1e3 / 300.0)} and out["rounds"] == 3


@pytest.mark.parametrize("task", ["place_wipe", "place_return", "wipe_return"])
def test_the_cached_state_is_the_field_by_field_state_to_the_bit(task, request):
    """agent_state (fixed entries cached per agent and sponge side) == agent_state_reference on
    expert-driven steps of every mode: objects lifted and moved, tiles wiped, goals switched."""
    from alter.experts import make_expert

    env = request.getfixturevalue(task)
    raw = env.env
    expert = make_expert(env)
    seen = []
    for mode in range(len(env.modes)):
        env.reset(seed=40 + mode, mode=mode)
        expert.reset()
        for t in range(160):
            if t % 4 == 0:
                for agent in range(env.n_agents):
                    state = O.agent_state(raw, agent)
                    assert np.array_equal(state, O.agent_state_reference(raw, agent)), (mode, t, agent)
                    seen.append(state)
            env.step(expert.act())
    seen = np.array(seen)
    moving = np.ptp(seen, axis=0) > 0
    offsets = [O.STATE_SLICES[name] for name in ("bar_from_pads_near", "sponge_from_pads_near")]
    assert any(moving[s].any() for s in offsets)  # the compared states did change
    if raw.HAS_SPONGE:
        assert moving[O.STATE_SLICES["dirt_mask"]].any() and moving[O.STATE_SLICES["sponge_pad_pos"]].any()


def _numpy_scalar_mat_to_quat(mat):
    """The conversion as first written, on numpy scalars (the reference for the float version)."""
    m = np.asarray(mat, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array((0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s))
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array(((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s))
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array(((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s))
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array(((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s))
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _numpy_scalar_quat_to_mat(q):
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        (
            (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
        )
    )


def test_quaternion_conversions_in_python_floats_match_the_numpy_scalar_ones_to_the_bit():
    rng = np.random.default_rng(0)
    quats = rng.normal(size=(4000, 4)) * rng.uniform(0.5, 2.0, size=(4000, 1))  # not unit: normalised inside
    # near half-turns about each axis: the trace <= 0 branches
    quats[:300, 0] *= 1e-3
    for axis in range(1, 4):
        quats[300 * axis : 300 * axis + 300, axis] *= 50.0
    branches = set()
    for q in quats:
        mat = O.quat_to_mat(q)
        assert np.array_equal(mat, _numpy_scalar_quat_to_mat(q))
        got = O.mat_to_quat(mat)
        assert np.array_equal(got, _numpy_scalar_mat_to_quat(mat))
        trace = np.trace(mat)
        branches.add(-1 if trace > 0 else int(np.argmax(np.diag(mat))))
    assert branches == {-1, 0, 1, 2}


class _StatePolicy:
    """Chunks (horizon 5) that depend on every observed number, so that a stale or wrong observation
    changes the run; it keeps what it saw."""

    def __init__(self):
        self.seen = []

    def act(self, observations, generator=None, row_generators=None):
        rows = []
        for o in observations:
            x = np.concatenate([o["state"], o["proprio"]]).astype(np.float64)
            self.seen.append(x)
            a = np.tanh(0.05 * np.sin(0.37 * np.arange(7)[:, None] + x[None, :]).sum(axis=1))
            rows.append(np.repeat(a[None], 5, axis=0))
        return np.array(rows, dtype=np.float32)


def test_the_rollout_observes_only_where_it_plans_and_runs_the_same_episode(place_wipe, monkeypatch):
    """run_episodes advances an env without forming its observations between plans
    (AlterEnv.advance) and observes when a plan needs them: the same observations, episode and end
    state as observing at every step."""
    from alter.envs.wrapper import AlterEnv
    from alter.rollout import run_episodes

    job = {"index": 0, "seed": 3, "mode": 1, "noise_seed": 0}
    observe, calls = AlterEnv.observe, []

    def counted(self):
        calls.append(self.t)
        return observe(self)

    monkeypatch.setattr(AlterEnv, "observe", counted)

    class StepOnly:  # the env without `advance`: the rollout then observes at every step
        def __getattr__(self, name):
            if name == "advance":
                raise AttributeError(name)
            return getattr(place_wipe, name)

    def run(env):
        policy, calls[:] = _StatePolicy(), []
        (result,) = run_episodes([env], policy, [job], replan_every=3, max_steps=31)
        return policy.seen, result, place_wipe.flat_state(), list(calls)

    lazy = run(place_wipe)
    every = run(StepOnly())
    assert lazy[3] == list(range(0, 31, 3))  # at reset, then at each plan
    assert every[3] == list(range(0, 32))  # at reset, then after every step
    assert np.array_equal(np.array(lazy[0]), np.array(every[0])) and len(lazy[0]) == 2 * 11
    assert {k: v for k, v in lazy[1].items() if k != "wall_s"} == {
        k: v for k, v in every[1].items() if k != "wall_s"
    }
    assert np.array_equal(lazy[2], every[2])


def test_envs_of_one_scene_share_a_compile_and_nothing_else():
    """Both envs of a scene copy one compiled MjModel, which stays as compiled (every array equal to
    a fresh compile of the same XML; each env then edits its own copy for rendering and the tiles):
    the two envs' models are equal array for array, run the same trajectory, and a change to one
    reaches neither the other nor the cache."""
    import mujoco

    from alter.envs import tasks

    tasks._COMPILED.clear()
    first, second = envs.make("wipe_return", seed=0), envs.make("wipe_return", seed=0)
    try:
        ((xml, cached),) = tasks._COMPILED.items()
        compiled = mujoco.MjModel.from_xml_string(xml)
        models = first.env.sim.model._model, second.env.sim.model._model
        arrays = [
            n for n in dir(compiled) if not n.startswith("_") and isinstance(getattr(compiled, n), np.ndarray)
        ]
        assert len(arrays) > 100
        for name in arrays:
            assert np.array_equal(getattr(cached, name), getattr(compiled, name), equal_nan=True), name
            assert np.array_equal(getattr(models[0], name), getattr(models[1], name), equal_nan=True), name
        assert np.array_equal(_random_rollout(first, seed=5, mode=1), _random_rollout(second, seed=5, mode=1))
        first.env.sim.model.geom_rgba[0, 0] = 0.123
        assert second.env.sim.model.geom_rgba[0, 0] != 0.123 and cached.geom_rgba[0, 0] != 0.123
    finally:
        first.close()
        second.close()


def test_close_frees_the_simulation_without_a_collection(monkeypatch):
    """close() drops the sim as robosuite's MjSim.free does (model, data, render context), without the
    gc.collect() per env that made a 16-env panel's close take 3 s; the model and data are freed by
    their last reference going, not by the collector."""
    import gc
    import sys

    env = envs.make("place_return", seed=0)
    env.reset(seed=1)
    sim = env.env.sim
    model, data = sim.model._model, sim.data._data
    held = sys.getrefcount(model), sys.getrefcount(data)
    collections = []
    monkeypatch.setattr(gc, "collect", lambda *args: collections.append(args))
    env.close()
    assert env.env.sim is None and env.env.viewer is None and env._renderers == {}
    assert not any(hasattr(sim, name) for name in ("model", "data", "_render_context_offscreen"))
    assert collections == []
    assert sys.getrefcount(model) < held[0] and sys.getrefcount(data) < held[1]


def test_robot_models_compiled_once_per_process():
    """Every robot's own MjModel (robosuite compiles one per robot as it loads it, before the scene
    places it) is compiled once per XML and process: later envs share it, it equals a fresh compile of
    its XML, and robosuite's own set_mujoco_model is back in place after each construction."""
    import mujoco
    from robosuite.models.robots.robot_model import RobotModel

    from alter.envs import tasks

    original = RobotModel.set_mujoco_model
    first, second = envs.make("place_wipe", seed=0), envs.make("place_wipe", seed=1)
    try:
        assert RobotModel.set_mujoco_model is original
        shared = [r.robot_model.mujoco_model for r in first.env.robots]
        assert shared == [r.robot_model.mujoco_model for r in second.env.robots]  # the same objects
        assert shared[0] is not shared[1]  # robot0_ and robot1_ are different XML
        for xml, model in tasks._ROBOT_MODELS.items():
            fresh = mujoco.MjModel.from_xml_string(xml)
            assert (model.nq, model.nbody, model.ngeom) == (fresh.nq, fresh.nbody, fresh.ngeom)
            for name in ("body_pos", "body_quat", "body_mass", "geom_size", "jnt_range", "dof_damping"):
                assert np.array_equal(getattr(model, name), getattr(fresh, name)), name
        assert any(model is shared[0] for model in tasks._ROBOT_MODELS.values())
    finally:
        first.close()
        second.close()
