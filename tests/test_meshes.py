"""Low-poly render copies of the arms' visual meshes: same scene, fewer triangles, physics untouched."""

import mujoco
import numpy as np
import pytest

import alter.envs as envs
from alter.envs import meshes


def grid_mesh(n=20, size=0.1):
    """A flat n x n grid of squares (2 n^2 triangles) of side `size`."""
    xs = np.linspace(0.0, size, n + 1)
    vertices = np.array([(x, y, 0.0) for y in xs for x in xs])
    faces = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            faces += [(a, a + 1, a + n + 2), (a, a + n + 2, a + n + 1)]
    return vertices, np.array(faces)


def test_vertex_clustering_merges_within_a_cell_and_keeps_winding():
    vertices, faces = grid_mesh()
    same_v, same_f = meshes.cluster_vertices(vertices, faces, 1e-6)
    assert len(same_f) == len(faces) and np.allclose(np.sort(same_v, axis=0), np.sort(vertices, axis=0))
    coarse_v, coarse_f = meshes.cluster_vertices(vertices, faces, 0.02)
    assert 0 < len(coarse_f) < len(faces) / 10
    # every kept vertex lies within one cell of the surface it came from, and all face up (+z normal)
    assert np.all(np.abs(coarse_v[:, 2]) < 1e-12) and coarse_v.min() >= 0 and coarse_v.max() <= 0.1
    a, b, c = (coarse_v[coarse_f[:, k]] for k in range(3))
    assert np.all(np.cross(b - a, c - a)[:, 2] > 0)
    assert len(np.unique(np.sort(coarse_f, axis=1), axis=0)) == len(coarse_f)  # no triangle twice


@pytest.fixture(scope="module")
def two_arm_xml():
    env = envs.make("place_wipe")
    try:
        yield env.env.model.get_xml(), env.env.sim.model._model
    finally:
        env.close()


def test_copies_compile_to_the_same_place_and_leave_physics_alone(two_arm_xml):
    xml, live = two_arm_xml
    exact = mujoco.MjModel.from_xml_string(meshes.simplify_xml(xml, 1e-9))  # copies, nothing merged
    low = mujoco.MjModel.from_xml_string(meshes.simplify_xml(xml))
    original = mujoco.MjModel.from_xml_string(xml)
    poses = []
    for model in (original, exact, low):
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        poses.append((data.geom_xpos.copy(), data.geom_xmat.copy()))
        # the bodies' masses and inertias, and every colliding geom, are the same
        assert np.array_equal(model.body_mass, original.body_mass)
        assert np.array_equal(model.body_inertia, original.body_inertia)
    visual = meshes.visual_mesh_geoms(original)
    assert np.abs(poses[1][0][visual] - poses[0][0][visual]).max() < 1e-6
    assert np.abs(poses[1][1][visual] - poses[0][1][visual]).max() < 1e-5
    colliding = [g for g in range(original.ngeom) if g not in set(visual)]
    assert np.array_equal(low.geom_dataid[colliding], original.geom_dataid[colliding])
    assert meshes.triangle_count(low) < 0.4 * meshes.triangle_count(original)
    assert meshes.triangle_count(live) == meshes.triangle_count(original)  # the live scene keeps its meshes


@pytest.mark.parametrize("task", ["place_return", "wipe_return", "place_wipe"])
def test_lowpoly_frames_match_full_frames_through_an_episode(task):
    """Same state, same colours and pad positions: frames differ only at mesh edges, and what an
    episode changes in the scene (wiped tiles vanish) changes the same pixels in both."""
    low = envs.make(task, obs=("state", "rgb"), image_size=64)
    full = envs.make(task, obs=("state", "rgb"), image_size=64, lowpoly=False)
    try:
        actions = np.random.default_rng(0).uniform(-1, 1, size=(25, low.n_agents, 7))
        for mode in (0, 1):
            frames, wiped = [], []
            for env in (low, full):
                env.reset(seed=11, mode=mode)
                for a in actions:
                    env.step(list(a))
                frames.append([env.render(camera) for camera in env.cameras])
                if env.env.HAS_SPONGE:  # wipe half the tiles by hand: their visibility must carry over
                    before = env.render(env.cameras[-1], 128)
                    env.env.wiped[::2] = True
                    env.env._show_tiles()
                    wiped.append((before, env.render(env.cameras[-1], 128)))
            for a, b in zip(*frames, strict=True):
                diff = np.abs(a.astype(int) - b.astype(int)).max(axis=2)
                assert diff.mean() < 4 and (diff > 40).mean() < 0.03, (task, mode, diff.mean())
            if wiped:
                changed = [np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 20 for a, b in wiped]
                assert changed[1].sum() > 5  # the tiles are in view (the tray hides most in place_wipe)
                assert (changed[0] & changed[1]).sum() > 0.9 * (changed[0] | changed[1]).sum()
            view = low._lowpoly_view  # white box: what sync copies from the live model
            live = low.env.sim.model._model
            assert np.array_equal(view.model.geom_rgba, live.geom_rgba)
            assert np.array_equal(view.model.geom_pos[view.kept], live.geom_pos[view.kept])
        assert np.array_equal(low.observe()[0]["state"], full.observe()[0]["state"])
    finally:
        low.close()
        full.close()
