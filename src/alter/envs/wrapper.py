"""AlterEnv: the thin multi-agent wrapper the rest of the project uses (see alter.envs for the API)."""

import mujoco
import numpy as np

from alter.envs import meshes, observations, scene
from alter.envs.models import shoulder_camera_name
from alter.envs.tasks import ENV_CLASSES
from alter.errors import AlterError
from alter.study import ROBOT

OBS_KEYS = ("state", "rgb")
FRONT_CAMERA = "frontview"
# In the two-arm task, the geoms (name prefixes) of each agent's partner's objects, as they show in
# its camera: what observations.PARTNER_FIELDS are in its state (robot 0 carries the tray, robot 1
# the sponge; the dirt is the sponge's task). Hidden, the table reads as that agent's source scene.
PARTNER_GEOM_PREFIXES = {0: ("sponge", "dirt_tile"), 1: ("tray", "dest_pad", "return_pad")}


def apply_fast_render(model) -> None:
    """Rendering fast path on a compiled model: no multisampling, no reflections, no shadows."""
    model.vis.quality.offsamples = 0
    model.mat_reflectance[:] = 0.0
    model.light_castshadow[:] = 0


def episode_streams(seed: int):
    """Two independent generators per episode seed: one picks the mode, one draws the initial state,
    so an episode's initial state does not depend on whether the caller chose its mode."""
    mode_seq, state_seq = np.random.SeedSequence(seed).spawn(2)
    return np.random.default_rng(mode_seq), np.random.default_rng(state_seq)


# a return sub-goal -> the milestone that shows its object left its start (tray off the dirt: the
# two-arm tray starts on the marker it returns to; sponge lifted: it starts on its pad)
RETURNS_NEED = {"tray_home": "tray_cleared", "sponge_home": "sponge_lifted"}


class AlterEnv:
    """One task with one robot per agent; every agent sees only its own sensors."""

    def __init__(
        self,
        task: str,
        robot: str = ROBOT,
        obs=("state",),
        image_size: int = scene.IMAGE_SIZE,
        seed: int | None = None,
        max_steps: int | None = None,
        control_freq: int = scene.CONTROL_FREQ,
        fast_render: bool = True,
        lowpoly: bool | None = None,
    ):
        if task not in ENV_CLASSES:
            raise AlterError(f"unknown task {task!r}; use one of {sorted(ENV_CLASSES)}")
        if robot not in scene.ROBOTS:
            raise AlterError(f"unknown robot {robot!r}; use one of {list(scene.ROBOTS)}")
        obs = tuple(obs)
        unknown = set(obs) - set(OBS_KEYS)
        if unknown or "state" not in obs:
            raise AlterError(f"obs {obs!r}: must contain 'state' and only keys from {OBS_KEYS}")
        self.task = task
        self.robot = robot
        self.obs_keys = obs
        self.image_size = int(image_size)
        self.control_freq = int(control_freq)
        self.max_steps = int(max_steps) if max_steps is not None else scene.EPISODE_CAP
        self.fast_render = fast_render
        self.lowpoly = fast_render if lowpoly is None else bool(lowpoly)  # render with low-poly arms
        self._lowpoly_view: meshes.LowPolyView | None = None
        self.env = ENV_CLASSES[task](
            robot=robot, control_freq=control_freq, horizon=self.max_steps, fast_render=fast_render
        )
        if fast_render:
            apply_fast_render(self.env.sim.model._model)
        self.n_agents = len(self.env.SLOTS)
        self.modes = list(self.env.MODES)
        self.slots = self.env.SLOTS
        self.cameras = [shoulder_camera_name(i) for i in range(self.n_agents)]
        self._seeds = np.random.default_rng(seed)
        self._renderers: dict[int, mujoco.Renderer] = {}
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[:] = (0, 1, 1, 0, 0, 0)  # visual geoms only, as robosuite renders
        self._scene_option.sitegroup[:] = 0
        self.seed = None
        self.mode = None
        self.t = 0
        self._success = False
        self._reached: dict[str, bool] = {}

    # --- episode ---------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, mode: int | str | None = None) -> list[dict]:
        """Start an episode. seed None draws one from the env's generator; mode None picks it from the seed."""
        if seed is None:
            seed = int(self._seeds.integers(2**31))
        mode_rng, state_rng = episode_streams(int(seed))
        if mode is None:
            mode = int(mode_rng.integers(len(self.modes)))
        elif isinstance(mode, str):
            if mode not in self.modes:
                raise AlterError(f"mode {mode!r} is not a mode of {self.task}; use one of {self.modes}")
            mode = self.modes.index(mode)
        elif not 0 <= int(mode) < len(self.modes):
            raise AlterError(f"mode {mode} out of range for {self.task} ({len(self.modes)} modes)")
        self.seed, self.mode, self.t, self._success = int(seed), int(mode), 0, False
        self.env.mode = self.mode
        self.env.rng = state_rng
        self.env.reset()
        self.env.update_wipe()
        self._reached = self.env.milestones()
        return self.observe()

    def step(self, actions):
        """Apply one 7-D action per agent (OSC delta pose in that robot's base frame + gripper):
        (observations, done, info)."""
        done, info = self.advance(actions)
        return self.observe(), done, info

    def advance(self, actions):
        """`step` without forming the observations: (done, info). The rollout loop observes only where
        a policy plans (alter.rollout.run_episodes); an observation depends on the state alone, so
        observing later gives what `step` would have returned."""
        if len(actions) != self.n_agents:
            raise ValueError(f"{self.task} expects {self.n_agents} actions, got {len(actions)}")
        flat = np.concatenate([np.asarray(a, dtype=float).reshape(7) for a in actions])
        reward, success = self.env.step(np.clip(flat, -1.0, 1.0))
        self.t += 1
        self._success = bool(success)
        for name, now in self.env.milestones().items():
            self._reached[name] = self._reached[name] or now
        done = self._success or self.t >= self.max_steps
        info = {"success": self._success, "reward": reward, "coverage": self.env.coverage(), "t": self.t}
        return done, info

    def success(self) -> bool:
        return self._success

    def subgoals(self) -> dict:
        """The task's success split into its parts for the current state (booleans), distances and
        coverage (floats), and the milestones reached at any step since reset (tray / sponge lifted,
        tray off the dirt): where an unsuccessful episode stopped making progress (alter.envs.scene).

        A return counts only once its object has left where it started (RETURNS_NEED): the two-arm
        tray starts on the marker it returns to, so a tray that never moved is not "home"; a sponge
        counts as home only after it was lifted (not pushed onto its pad). A successful episode keeps
        its returns, so the parts' AND is still the success."""
        parts = {**self.env.subgoals(), **self._reached}
        for name, moved in RETURNS_NEED.items():
            if name in parts and moved in parts:
                parts[name] = bool(parts[name] and (parts[moved] or self._success))
        return parts

    @property
    def mode_name(self) -> str:
        return self.modes[self.mode]

    # --- observations ------------------------------------------------------------------------------
    def observe(self) -> list[dict]:
        out = []
        for agent in range(self.n_agents):
            o = {
                "state": observations.agent_state(self.env, agent),
                "proprio": observations.agent_proprio(self.env, agent),
            }
            if "rgb" in self.obs_keys:
                o["rgb"] = self.render(self.cameras[agent])
            out.append(o)
        return out

    def render(self, camera: str, size: int | None = None, hide=()) -> np.ndarray:
        """RGB image (uint8, H x W x 3, right side up) from a named camera of the scene.

        With `lowpoly` (the default with `fast_render`), the frame comes from a render-only copy of
        the scene whose robot visual meshes are simplified (alter.envs.meshes), posed like the live
        one: ~2x faster on llvmpipe; the simulation itself is untouched. `hide` (geom ids, e.g.
        `partner_geoms(agent)`) leaves those geoms out of this frame only (alpha 0 while the scene is
        built, then restored; colours do not enter the physics)."""
        size = int(size or self.image_size)
        model, data = self.env.sim.model._model, self.env.sim.data._data
        if self.lowpoly:
            if self._lowpoly_view is None:
                self._lowpoly_view = meshes.LowPolyView(model, self.env.model.get_xml())
                apply_fast_render(self._lowpoly_view.model)
            data = self._lowpoly_view.sync(model, data)
            model = self._lowpoly_view.model
        renderer = self._renderers.get(size)
        if renderer is None:
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
            model.vis.global_.offheight = max(model.vis.global_.offheight, size)
            renderer = self._renderers[size] = mujoco.Renderer(model, size, size)
        hidden = np.asarray(hide, dtype=np.int64)
        alpha = model.geom_rgba[hidden, 3].copy()
        model.geom_rgba[hidden, 3] = 0.0  # MuJoCo leaves fully transparent geoms out of the scene
        try:
            renderer.update_scene(data, camera=camera, scene_option=self._scene_option)
        finally:
            model.geom_rgba[hidden, 3] = alpha
        return renderer.render()

    def partner_geoms(self, agent: int) -> np.ndarray:
        """Ids of the geoms of a two-arm agent's partner's objects (PARTNER_GEOM_PREFIXES): what
        `render(..., hide=...)` leaves out so that the agent's camera shows its source scene's objects
        only, as `observations.hide_partner_objects` does for its state (a diagnostic only)."""
        if self.n_agents != 2 or agent not in PARTNER_GEOM_PREFIXES:
            raise ValueError(f"agent {agent}: only the two-arm task's agents 0 and 1 have a partner")
        model = self.env.sim.model._model
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(model.ngeom)]
        return np.array(
            [g for g, name in enumerate(names) if name.startswith(PARTNER_GEOM_PREFIXES[agent])],
            dtype=np.int64,
        )

    # --- simulator state ---------------------------------------------------------------------------
    def flat_state(self) -> np.ndarray:
        """Flattened MuJoCo state (time, qpos, qvel), the robomimic `states` convention."""
        return self.env.sim.get_state().flatten()

    def replay_state(self, flat_state) -> None:
        """Set a stored state and advance the dirt mask and the tray's goal as the live episode did
        (call in order from t=0, after reset with the episode's seed and mode)."""
        self.env.set_flat_state(flat_state)
        self.env.update_wipe()
        self.env.update_tray_goal()

    def close(self) -> None:
        """Frees the renderers and the simulation as robosuite's close does, but without its garbage
        collection: MjSim.free ends with gc.collect(), about 0.2 s in a process that holds a policy,
        and a panel closes 16 envs (3 of a panel's 65 s). What the collection would reclaim, Python's
        own collector reclaims later."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
        self.env._destroy_viewer()
        sim, self.env.sim = self.env.sim, None
        if sim is not None:
            del sim._render_context_offscreen, sim.data, sim.model  # MjSim.free, less its gc.collect()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
