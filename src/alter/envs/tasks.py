"""The three robosuite environments: TwoArmPlaceWipe and the single-arm source tasks.

They share one scene (alter.envs.models) and one set of constants (alter.envs.scene); a task says
which robot slots it fills and which objects it has. Observations are not robosuite observables:
alter.envs.observations builds each agent's view, and the step loop skips robosuite's per-substep
observable updates and bookkeeping (the physics and the controller calls are the same as robosuite's).
"""

import copy
import logging
import xml.etree.ElementTree as ET
from collections import OrderedDict

import mujoco
import numpy as np
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.environments.manipulation.two_arm_env import TwoArmEnv
from robosuite.models.robots.robot_model import RobotModel
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.binding_utils import MjSim

from alter.envs import models, scene
from alter.envs.control import ArmGroup, ArmTorques, full_mass_matrix
from alter.study import COLLAB_TASK, PLACE_RETURN, ROBOT, WIPE_RETURN

logging.getLogger("robosuite_logs").setLevel(logging.WARNING)  # one INFO line per controller load otherwise

INITIALIZATION_NOISE = {"magnitude": 0.02, "type": "gaussian"}  # robosuite's default joint noise (rad)
_COMPILED: dict[str, mujoco.MjModel] = {}  # this process's compiled scenes, by their XML text
_ROBOT_MODELS: dict[str, mujoco.MjModel] = {}  # this process's compiled robot-only models, by their XML


def _compiled(cache: dict[str, mujoco.MjModel], xml: str) -> mujoco.MjModel:
    """The MjModel of `xml`, compiled on its first request in this process and kept in `cache`."""
    if xml not in cache:
        cache[xml] = mujoco.MjModel.from_xml_string(xml)
    return cache[xml]


def _robot_model_once(robot_model: RobotModel, mujoco_model: mujoco.MjModel | None = None) -> None:
    """RobotModel.set_mujoco_model with each robot's own XML compiled once per process. robosuite
    compiles every robot alone when it loads it (Robot.load_model, the XML that RobotModel.get_model
    compiles) and keeps the MjModel in `robot_model.mujoco_model`, which neither robosuite nor this
    project reads; the compile took 48 ms a robot, 1.5 s of a two-arm panel's 16 envs. Robots with the
    same XML share one MjModel."""
    if mujoco_model is None:
        mujoco_model = _compiled(_ROBOT_MODELS, ET.tostring(robot_model.root, encoding="unicode"))
    robot_model.mujoco_model = mujoco_model


class AlterScene:
    """Mixin with everything the three tasks share. Subclasses set the class attributes below."""

    TASK = ""
    MODES: tuple[str, ...] = ()
    SLOTS: tuple[int, ...] = ()  # robot slot of each agent (0: -Y side, 1: +Y side)
    HAS_TRAY = False
    HAS_SPONGE = False  # the sponge, the dirt patch and the sponge pad come together

    def __init__(
        self,
        robot=ROBOT,
        control_freq=scene.CONTROL_FREQ,
        horizon=scene.EPISODE_CAP,
        fast_render=True,
        fast_control=True,
        initialization_noise=INITIALIZATION_NOISE,
        seed=None,
    ):
        self.robot_name = robot
        self.fast_render = fast_render
        self.fast_control = fast_control
        self.compiled_substeps = True  # with fast_control: the substeps in one compiled call (_substeps)
        self.mode = 0
        self.tray_parked = False  # two-arm task: the tray has rested on its waiting pad this episode
        self.wiped = np.zeros(scene.N_TILES, dtype=bool)
        self.base_rot = [models.yaw_matrix(scene.BASE_YAW[s]) for s in self.SLOTS]
        self.base_pos = [scene.BASE_POS[s].copy() for s in self.SLOTS]
        self._fixed_states = {}  # observations._fixed_state's cache: per (agent, sponge side)
        n = len(self.SLOTS)
        super().__init__(
            robots=[robot] * n,
            controller_configs=load_composite_controller_config(robot=robot),
            base_types="NullMount" if fast_render else "default",
            gripper_types=scene.GRIPPERS[robot],
            initialization_noise=initialization_noise,
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=False,
            control_freq=control_freq,
            horizon=horizon,
            ignore_done=True,
            hard_reset=False,
            renderer="mujoco",
            seed=seed,
        )

    # --- model -----------------------------------------------------------------------------------
    def _initialize_sim(self, xml_string=None):
        """robosuite's MujocoEnv._initialize_sim, with each scene's XML compiled once per process: a
        later env of the same scene gets a copy of that MjModel (mj_copyModel: the same model, its own
        memory; a compile takes ~0.13 s of an env's ~0.2 s construction, and a panel builds 16)."""
        xml = xml_string if xml_string else self.model.get_xml()
        for processor in self._xml_processors:
            xml = processor(xml)
        self.sim = MjSim(copy.copy(_compiled(_COMPILED, xml)))
        self.sim.forward()
        self.initialize_time(self.control_freq)

    def _load_robots(self):
        """robosuite's, with each robot's own XML compiled once per process (`_robot_model_once`)."""
        original = RobotModel.set_mujoco_model
        RobotModel.set_mujoco_model = _robot_model_once
        try:
            super()._load_robots()
        finally:
            RobotModel.set_mujoco_model = original

    def _load_model(self):
        super()._load_model()
        for agent, (robot, slot) in enumerate(zip(self.robots, self.SLOTS, strict=True)):
            robot.robot_model.set_base_ori(np.array((0.0, 0.0, scene.BASE_YAW[slot])))
            robot.robot_model._elements["root_body"].set("pos", " ".join(map(str, scene.BASE_POS[slot])))
            models.add_shoulder_camera(robot.robot_model, agent, slot)
        arena = models.build_arena(self.HAS_TRAY, self.HAS_SPONGE, self.SLOTS, pedestals=self.fast_render)
        objects = []
        if self.HAS_TRAY:
            self.tray = models.HandledTray()
            objects.append(self.tray)
        if self.HAS_SPONGE:
            self.sponge = models.make_sponge()
            objects.append(self.sponge)
        self.model = ManipulationTask(
            mujoco_arena=arena, mujoco_robots=[r.robot_model for r in self.robots], mujoco_objects=objects
        )

    def _setup_references(self):
        super()._setup_references()
        m = self.sim.model
        if self.HAS_TRAY:
            self.tray_site_id = m.site_name2id(self.tray.naming_prefix + "base_centre")
            self.tray_body_id = m.body_name2id(self.tray.root_body)
            self.tray_qpos_addr = m.get_joint_qpos_addr(self.tray.joints[0])[0]
            self.dest_pad_geom_ids = [m.geom_name2id(models.dest_pad_name(i)) for i in range(2)]
        if self.HAS_SPONGE:
            self.sponge_body_id = m.body_name2id(self.sponge.root_body)
            self.sponge_qpos_addr = m.get_joint_qpos_addr(self.sponge.joints[0])[0]
            self.tile_geom_ids = np.array([m.geom_name2id(models.tile_name(i)) for i in range(scene.N_TILES)])
            self.sponge_pad_geom_id = m.geom_name2id("sponge_pad")
        self.grip_site_ids = [r.eef_site_id["right"] for r in self.robots]
        self.fingerpad_geom_ids = [_fingerpad_geoms(m, r.gripper["right"]) for r in self.robots]
        self._ctrl_ranges = [
            {
                part: (
                    np.asarray(idx),
                    m.actuator_ctrlrange[idx, 0].copy(),
                    m.actuator_ctrlrange[idx, 1].copy(),
                )
                for part, idx in r._ref_actuators_indexes_dict.items()
            }
            for r in self.robots
        ]

    def _setup_observables(self):
        return OrderedDict()  # agents' observations are built by alter.envs.observations

    # --- modes and reset -------------------------------------------------------------------------
    @property
    def target_pad(self) -> int:
        """Destination pad the tray visits in this mode (tray tasks only)."""
        return self.mode % 2 if self.TASK == PLACE_RETURN else self.mode // 2

    @property
    def tray_returns(self) -> bool:
        """The tray's goal is now the return pad: place-return's backward modes from the start; the
        two-arm task once robot 0 has set the tray down on its waiting pad (update_tray_goal)."""
        if self.TASK == PLACE_RETURN:
            return self.mode >= 2
        return self.tray_parked

    def update_tray_goal(self) -> None:
        """Latch `tray_parked` when the two-arm task's tray first rests on its waiting pad, and redraw
        the pads then (called after every step and by AlterEnv.replay_state)."""
        if self.TASK != COLLAB_TASK or self.tray_parked:
            return
        pad = scene.table_point(scene.DEST_PAD_OFFSETS[self.target_pad])
        if scene.tray_on(self.tray_pos(), pad, scene.DEST_PAD_HALF):
            self.tray_parked = True
            self._draw_pads()

    def _draw_pads(self) -> None:
        """The pad that is the tray's goal now is green, the other grey; none is green while it returns."""
        returning = self.tray_returns
        for i, gid in enumerate(self.dest_pad_geom_ids):
            target = i == self.target_pad and not returning
            self.sim.model.geom_rgba[gid] = models.TARGET_PAD_RGBA if target else models.OTHER_PAD_RGBA

    @property
    def sponge_side(self) -> int:
        return self.mode % 2

    def _reset_internal(self):
        super()._reset_internal()
        m, data = self.sim.model, self.sim.data
        if self.HAS_TRAY:
            start = self.tray_start_offset()
            jitter = self.rng.uniform(-scene.TRAY_SPAWN_JITTER, scene.TRAY_SPAWN_JITTER, size=2)
            centre = scene.table_point(np.add(start, jitter), scene.TRAY_REST_Z)
            data.qpos[self.tray_qpos_addr : self.tray_qpos_addr + 7] = np.concatenate(
                [centre - self.tray.base_offset, (1.0, 0.0, 0.0, 0.0)]
            )
            self.tray_parked = False
            self._draw_pads()
        if self.HAS_SPONGE:
            jitter = self.rng.uniform(-scene.SPONGE_SPAWN_JITTER, scene.SPONGE_SPAWN_JITTER, size=2)
            centre = scene.table_point(
                np.add(scene.SPONGE_SPAWN_OFFSETS[self.sponge_side], jitter), scene.SPONGE_REST_Z
            )
            data.qpos[self.sponge_qpos_addr : self.sponge_qpos_addr + 7] = np.concatenate(
                [centre, (1, 0, 0, 0)]
            )
            pad = scene.table_point(
                scene.SPONGE_PAD_OFFSETS[self.sponge_side], m.geom_pos[self.sponge_pad_geom_id][2]
            )
            m.geom_pos[self.sponge_pad_geom_id] = pad
        self.wiped[:] = False
        self._show_tiles()
        # robosuite rebuilds the controllers at every reset
        self._arms = [ArmTorques(self.sim, robot) for robot in self.robots]
        self._arm_group = ArmGroup.of(self._arms)
        self._mass_matrix = np.zeros((m.nv, m.nv))

    def tray_start_offset(self):
        """Table-centre offset where the tray spawns in the current mode."""
        return scene.RETURN_PAD_OFFSET

    def _show_tiles(self):
        if self.HAS_SPONGE:
            self.sim.model.geom_rgba[self.tile_geom_ids, 3] = np.where(self.wiped, 0.0, 1.0)

    def update_wipe(self) -> None:
        """Mark the tiles under the sponge as wiped (called after every env step and at reset)."""
        if not self.HAS_SPONGE:
            return
        under = scene.tiles_under_sponge(self.sponge_pos())
        if np.any(under & ~self.wiped):
            self.wiped |= under
            self._show_tiles()

    # --- stepping ----------------------------------------------------------------------------------
    def step(self, action):
        """One control step: robosuite's lite-physics substep loop (step1, controller, step2) without
        its per-substep observable updates (_substeps). Returns (reward, success)."""
        action = np.asarray(action, dtype=float)
        split = [action[7 * i : 7 * i + 7] for i in range(len(self.robots))]
        self.timestep += 1
        self._substeps(split, round(self.control_timestep / self.model_timestep))
        self.cur_time += self.control_timestep
        self.update_wipe()
        self.update_tray_goal()
        success = self._check_success()
        return float(success), success

    def _substeps(self, split, n_substeps: int) -> None:
        """The control step's physics substeps. With fast_control the torques come from
        alter.envs.control.ArmTorques (robosuite's arithmetic, fewer Python calls); with
        compiled_substeps too, the substeps run in one compiled call against MuJoCo's C API
        (ArmGroup.control_step: the same calls in the same order), or all but the first when an arm
        takes robosuite's own goal code on this step (ArmGroup.later_substeps). Without fast_control
        the torques come from robosuite's FixedBaseRobot.control."""
        group = self._arm_group if self.fast_control and self.compiled_substeps else None
        if group is not None and group.control_step(self.sim, split, n_substeps, self._mass_matrix):
            return
        ctrl = self.sim.data.ctrl
        for k in range(1 if group is not None else n_substeps):
            self.sim.step1()
            if self.fast_control:
                mass_matrix = full_mass_matrix(self.sim, self._mass_matrix)
                if k > 0:
                    for arm in self._arms:
                        arm.apply(mass_matrix, ctrl)
                else:
                    for arm, a in zip(self._arms, split, strict=True):
                        arm.policy_substep(a, mass_matrix, ctrl)
            else:
                for robot, ranges, a in zip(self.robots, self._ctrl_ranges, split, strict=True):
                    self._control(robot, ranges, a, k == 0)
            self.sim.step2()
        if group is not None:
            group.later_substeps(self.sim, n_substeps - 1, self._mass_matrix)

    def _control(self, robot, ranges, action, policy_step):
        """robosuite's FixedBaseRobot.control without its asserts and proprio buffers."""
        cc = robot.composite_controller
        cc.update_state()
        if policy_step:
            cc.set_goal(action)
        ctrl = self.sim.data.ctrl
        for part, applied in cc.run_controller(robot._enabled_parts).items():
            idx, low, high = ranges[part]
            ctrl[idx] = np.clip(applied, low, high)

    def reward(self, action=None):
        return float(self._check_success())

    # --- privileged state (experts, observations, tests) -----------------------------------------
    def tray_pos(self):
        return np.array(self.sim.data.site_xpos[self.tray_site_id])

    def tray_quat(self):
        return np.array(self.sim.data.body_xquat[self.tray_body_id])  # w, x, y, z

    def sponge_pos(self):
        return np.array(self.sim.data.body_xpos[self.sponge_body_id])

    def sponge_quat(self):
        return np.array(self.sim.data.body_xquat[self.sponge_body_id])

    def eef_pos(self, agent):
        return np.array(self.sim.data.site_xpos[self.grip_site_ids[agent]])

    def eef_mat(self, agent):
        return np.array(self.sim.data.site_xmat[self.grip_site_ids[agent]]).reshape(3, 3)

    def finger_gap(self, agent):
        a, b = self.fingerpad_geom_ids[agent]
        return float(np.linalg.norm(self.sim.data.geom_xpos[a] - self.sim.data.geom_xpos[b]))

    def pad_midpoint(self, agent):
        """Midpoint of the two finger pads (where a grasped object sits)."""
        a, b = self.fingerpad_geom_ids[agent]
        return 0.5 * (self.sim.data.geom_xpos[a] + self.sim.data.geom_xpos[b])

    def coverage(self):
        return scene.coverage(self.wiped)

    def milestones(self) -> dict:
        """scene.milestones of the current state, and in the two-arm task scene.partner_reaches (the
        wrapper ORs them over an episode)."""
        two_arm = len(self.SLOTS) == 2
        tray = self.tray_pos() if self.HAS_TRAY else None
        sponge = self.sponge_pos() if self.HAS_SPONGE else None
        out = scene.milestones(tray, sponge, two_arm=two_arm)
        if two_arm:
            out.update(scene.partner_reaches(tray, sponge, [self.pad_midpoint(0), self.pad_midpoint(1)]))
        return out

    def set_flat_state(self, flat_state) -> None:
        """Set qpos/qvel from a flattened MuJoCo state and update derived quantities (not the tiles)."""
        self.sim.set_state_from_flattened(np.asarray(flat_state))
        self.sim.forward()


def _fingerpad_geoms(model, gripper) -> tuple[int, int]:
    """Geom ids of the left and right finger pads (robosuite 1.5.2 lists wrong names for XArm7's)."""
    names = set(model.geom_names)
    ids = []
    for side in ("left", "right"):
        listed = [g for g in gripper.important_geoms[f"{side}_fingerpad"] if g in names]
        if not listed:
            listed = sorted(g for g in names if g.startswith(gripper.naming_prefix + f"{side}_finger_pad"))
        ids.append(model.geom_name2id(listed[0]))
    return ids[0], ids[1]


class TwoArmPlaceWipe(AlterScene, TwoArmEnv):
    """Robot 0 parks the tray on a waiting pad and returns it; robot 1 wipes the dirt under it."""

    TASK = COLLAB_TASK
    MODES = scene.TWO_ARM_MODES
    SLOTS = (0, 1)
    HAS_TRAY = True
    HAS_SPONGE = True

    def _check_success(self):
        return scene.two_arm_success(self.tray_pos(), self.sponge_pos(), self.wiped, self.sponge_side)

    def subgoals(self) -> dict:
        return scene.two_arm_subgoals(self.tray_pos(), self.sponge_pos(), self.wiped, self.sponge_side)


class PlaceReturn(AlterScene, ManipulationEnv):
    """Source task in robot 0's slot: tray from the centre to a pad (forward) or back (backward)."""

    TASK = PLACE_RETURN
    MODES = scene.PLACE_MODES
    SLOTS = (0,)
    HAS_TRAY = True

    def tray_start_offset(self):
        return scene.RETURN_PAD_OFFSET if self.mode < 2 else scene.DEST_PAD_OFFSETS[self.mode - 2]

    def _check_success(self):
        return scene.place_success(self.tray_pos(), self.mode)

    def subgoals(self) -> dict:
        return scene.place_subgoals(self.tray_pos(), self.mode)


class WipeReturn(AlterScene, ManipulationEnv):
    """Source task in robot 1's slot: pick the sponge, wipe the dirt, put the sponge on its pad."""

    TASK = WIPE_RETURN
    MODES = scene.WIPE_MODES
    SLOTS = (1,)
    HAS_SPONGE = True

    def _check_success(self):
        return scene.wipe_success(self.sponge_pos(), self.wiped, self.sponge_side)

    def subgoals(self) -> dict:
        return scene.wipe_subgoals(self.sponge_pos(), self.wiped, self.sponge_side)


ENV_CLASSES = {cls.TASK: cls for cls in (PlaceReturn, WipeReturn, TwoArmPlaceWipe)}
