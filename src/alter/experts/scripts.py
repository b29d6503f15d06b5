"""Scripted experts for the three tasks, built from alter.experts.motion phases.

They read privileged simulator state (object poses, the dirt mask) through the robosuite-level env.
The two-arm expert coordinates the way the task demands: robot 1 picks the sponge and waits until
the tray is off the dirt; robot 0 holds the tray on its waiting pad until the dirt is wiped and the
sponge lifted away, then returns the tray. Both waits are conditions on the scene (not on the other
arm's script), so either arm's script can partner a policy on the other arm (the ceiling diagnostic).
`PlaceWipeExpert.set_pace` slows one arm's approach for the next episode, so that the demos show each
arm waiting for the other (robot 0 holding a parked tray over dirty tiles, robot 1 holding the sponge
ready over a covered patch).
"""

import numpy as np

from alter.envs import scene
from alter.experts.motion import CLOSE, OPEN, ArmScript, Phase
from alter.study import COLLAB_TASK, PLACE_RETURN, WIPE_RETURN

UP = np.array((0.0, 0.0, 1.0))
BAR_ABOVE_BASE = scene.TRAY_BAR_Z - scene.TRAY_REST_Z  # bar centre above the tray's base centre
CARRY_LIFT = 0.08  # tray base lifted this high above the table while carried
HOVER = 0.07  # approach height above a grasp point
GRASP_STEPS = 8  # steps the fingers get to close or open
SPONGE_CLEAR = 0.03  # sponge centre this far above its rest height: lifted off the table
WIPE_HEIGHT = scene.SPONGE_REST_Z + 0.004  # sponge centre while wiping (the wipe needs < table + 4 cm)
# The wipe expert has lost the sponge when its fingers, commanded closed on it, have closed to under
# LOST_GAP (the sponge is 6 cm across; the pads hold it ~6.6 cm apart) for LOST_STEPS steps in a row.
LOST_GAP = 0.03
LOST_STEPS = 5


class TrayMover:
    """Phases for the tray arm: pick at the bar, carry, place, release (goals are tray-base xy)."""

    def __init__(self, env, arm: ArmScript):
        self.env, self.arm = env, arm

    def bar(self):
        """Grip-site target that puts the finger pads on the middle of the handle bar."""
        return self.env.tray_pos() + BAR_ABOVE_BASE * UP + self.arm.pad_offset()

    def pick(self, prefix="") -> list[Phase]:
        return [
            Phase(prefix + "above_tray", lambda: self.bar() + HOVER * UP, tol=0.01, still=True),
            Phase(prefix + "descend_tray", lambda: self.bar(), tol=0.008, speed=0.6),
            Phase(
                prefix + "grasp_tray",
                lambda: self.bar(),
                grip=CLOSE,
                tol=0.05,
                settle=GRASP_STEPS,
            ),
            Phase(
                prefix + "lift_tray",
                lambda: self._tray_goal(self.env.tray_pos()[:2], CARRY_LIFT),
                grip=CLOSE,
                tol=0.02,
            ),
        ]

    def _tray_goal(self, xy, lift):
        """Grip-site target that moves the tray's base centre to (xy, rest height + lift)."""
        goal = np.array((xy[0], xy[1], scene.TRAY_REST_Z + lift))
        # feedback on where the tray really is (absorbs slip in the grasp)
        return self.env.eef_pos(self.arm.agent) + goal - self.env.tray_pos()

    def place(self, goal_xy, prefix="", release=True) -> list[Phase]:
        phases = [
            Phase(
                prefix + "carry_tray",
                lambda: self._tray_goal(goal_xy, CARRY_LIFT),
                grip=CLOSE,
                tol=0.012,
                speed=0.9,
                timeout=150,
            ),
            Phase(
                prefix + "lower_tray",
                lambda: self._tray_goal(goal_xy, 0.002),
                grip=CLOSE,
                tol=0.004,
                speed=0.4,
                timeout=60,
                precise=True,
            ),
        ]
        if release:
            phases += self.release(prefix)
        return phases

    def release(self, prefix="") -> list[Phase]:
        here = self.arm.pinned()
        return [
            Phase(prefix + "release_tray", here, grip=OPEN, tol=0.05, settle=GRASP_STEPS, precise=True),
            Phase(prefix + "retreat", lambda: here() + 0.08 * UP, tol=0.03),
        ]


class SpongeMover:
    """Phases for the sponge arm: pick, wipe the dirt in a serpentine, put on the pad, release."""

    def __init__(self, env, arm: ArmScript):
        self.env, self.arm = env, arm

    def _sponge_goal(self, xyz):
        return self.env.eef_pos(self.arm.agent) + np.asarray(xyz) - self.env.sponge_pos()

    def pick(self) -> list[Phase]:
        # finger pads on the sponge's upper half
        grasp = lambda: self.env.sponge_pos() + 0.012 * UP + self.arm.pad_offset()  # noqa: E731
        return [
            Phase("above_sponge", lambda: grasp() + HOVER * UP, tol=0.01, still=True),
            Phase("descend_sponge", grasp, tol=0.008, speed=0.6),
            Phase("grasp_sponge", grasp, grip=CLOSE, tol=0.05, settle=GRASP_STEPS),
            Phase(
                "lift_sponge",
                lambda: self._sponge_goal(self._lifted(self.env.sponge_pos()[:2])),
                grip=CLOSE,
                tol=0.02,
            ),
        ]

    @staticmethod
    def _lifted(xy, lift=0.08):
        return np.array((xy[0], xy[1], scene.SPONGE_REST_Z + lift))

    def wait_point(self):
        """Where the sponge waits for the dirt to clear: beside the patch, on robot 1's side."""
        side_x = scene.SPONGE_SPAWN_OFFSETS[self.env.sponge_side][0]
        return scene.table_point((0.5 * side_x, 0.16), scene.SPONGE_REST_Z + 0.10)

    def wait(self, until) -> list[Phase]:
        return [
            Phase(
                "wait_dirt",
                lambda: self._sponge_goal(self.wait_point()),
                grip=CLOSE,
                until=until,
                timeout=400,
            )
        ]

    def wipe(self) -> list[Phase]:
        """A serpentine over the patch: two passes along x at y = -/+ 2.5 cm covers all 40 tiles."""
        side_x = scene.SPONGE_SPAWN_OFFSETS[self.env.sponge_side][0]
        sx = np.sign(side_x)  # start from the spawn side, finish toward the pad side
        x_reach = scene.DIRT_HALF[0] - scene.SPONGE_HALF[0] + 0.01
        y_lane = 0.025
        points = [
            (sx * x_reach, y_lane),
            (-sx * x_reach, y_lane),
            (-sx * x_reach, -y_lane),
            (sx * x_reach, -y_lane),
        ]
        phases = [
            Phase(
                "over_dirt",
                lambda: self._sponge_goal(self._lifted(np.multiply(points[0], 1.0), 0.05)),
                grip=CLOSE,
                tol=0.02,
            ),
        ]
        for i, (x, y) in enumerate(points):
            p = scene.table_point((x, y), WIPE_HEIGHT)
            phases.append(
                Phase(
                    f"wipe{i}", lambda p=p: self._sponge_goal(p), grip=CLOSE, tol=0.012, speed=0.8, timeout=60
                )
            )
        return phases

    def place(self) -> list[Phase]:
        pad = scene.table_point(scene.SPONGE_PAD_OFFSETS[self.env.sponge_side])[:2]
        return [
            Phase(
                "lift_off_dirt",
                lambda: self._sponge_goal(self._lifted(self.env.sponge_pos()[:2], 0.06)),
                grip=CLOSE,
                tol=0.02,
            ),
            Phase(
                "carry_sponge",
                lambda: self._sponge_goal(self._lifted(pad, 0.06)),
                grip=CLOSE,
                tol=0.02,
                timeout=150,
            ),
            Phase(
                "lower_sponge",
                lambda: self._sponge_goal(self._lifted(pad, 0.001)),
                grip=CLOSE,
                tol=0.006,
                speed=0.5,
                timeout=60,
                precise=True,
            ),
            *self.release(),
        ]

    def let_go(self) -> list[Phase]:
        """Open the fingers and rise from where the arm is (before picking a lost sponge again)."""
        here = self.arm.pinned()
        return [Phase("let_go", lambda: here() + HOVER * UP, grip=OPEN, tol=0.02, settle=GRASP_STEPS)]

    def release(self) -> list[Phase]:
        here = self.arm.pinned()
        return [
            Phase("release_sponge", here, grip=OPEN, tol=0.05, settle=GRASP_STEPS, precise=True),
            Phase("retreat", lambda: here() + 0.08 * UP, tol=0.03),
        ]


class Expert:
    """Scripted expert for an AlterEnv: `reset()` after env.reset(), then `act()` each step."""

    def __init__(self, env):
        self.env = env  # AlterEnv

    def reset(self) -> None:
        raw = self.env.env
        self.arms = [ArmScript(raw, i) for i in range(self.env.n_agents)]
        self._plan(raw)

    def _plan(self, raw) -> None:
        raise NotImplementedError

    @property
    def done(self) -> bool:
        return all(arm.done for arm in self.arms)

    def act(self) -> list[np.ndarray]:
        return [arm.act() for arm in self.arms]


class PlaceReturnExpert(Expert):
    def _plan(self, raw):
        mover = TrayMover(raw, self.arms[0])
        if raw.mode < 2:
            goal = scene.table_point(scene.DEST_PAD_OFFSETS[raw.mode])[:2]
        else:
            goal = scene.table_point(scene.RETURN_PAD_OFFSET)[:2]
        self.arms[0].extend(mover.pick() + mover.place(goal))


class WipeReturnExpert(Expert):
    """Pick the sponge, wipe, put it on its pad. With `set_recoveries(n)`, n > 0, the arm picks the
    sponge up again, at most n times an episode, when it has lost it (LOST_GAP) between the grasp and
    the release: let go, pick, wipe again if the loss came before the wipe was done, then place.
    `recovered` counts the episode's recoveries."""

    recoveries = 0  # the default expert never recovers (the demos of earlier runs)
    HOLDING = ("lift_sponge", "over_dirt", "wipe0", "wipe1", "wipe2", "wipe3",
               "lift_off_dirt", "carry_sponge", "lower_sponge")  # fmt: skip

    def set_recoveries(self, n: int) -> None:
        if n < 0:
            raise ValueError(f"recoveries = {n}: must be >= 0")
        self.recoveries = int(n)

    def _plan(self, raw):
        self.mover = SpongeMover(raw, self.arms[0])
        self.recovered = 0
        self._lost_steps = 0
        self.arms[0].extend(self.mover.pick() + self.mover.wipe() + self.mover.place())

    def act(self) -> list[np.ndarray]:
        if self.recoveries > self.recovered:
            self._watch()
        return super().act()

    def _watch(self) -> None:
        arm, raw = self.arms[0], self.env.env
        lost = arm.phase_name in self.HOLDING and raw.finger_gap(arm.agent) < LOST_GAP
        self._lost_steps = self._lost_steps + 1 if lost else 0
        if self._lost_steps < LOST_STEPS:
            return
        self.recovered += 1
        self._lost_steps = 0
        wipe_left = self.HOLDING.index(arm.phase_name) < self.HOLDING.index("lift_off_dirt")
        arm.replan(
            self.mover.let_go()
            + self.mover.pick()
            + (self.mover.wipe() if wipe_left else [])
            + self.mover.place()
        )


class PlaceWipeExpert(Expert):
    """Tray arm (robot 0) and sponge arm (robot 1); `set_pace` slows an arm's approach phases."""

    pace = (1.0, 1.0)  # speed factor of each arm's phases up to its wait (1 = the scripted speed)

    def set_pace(self, tray: float = 1.0, sponge: float = 1.0) -> None:
        """Speed factors for the next episode: robot 0's phases until it rests the tray on its pad,
        robot 1's until it waits with the sponge lifted (the later phases keep their speed)."""
        if not (0.0 < tray <= 1.0 and 0.0 < sponge <= 1.0):
            raise ValueError(f"pace factors must lie in (0, 1]: {tray}, {sponge}")
        self.pace = (float(tray), float(sponge))

    def _plan(self, raw):
        tray = TrayMover(raw, self.arms[0])
        sponge = SpongeMover(raw, self.arms[1])
        wait_pad = scene.table_point(scene.DEST_PAD_OFFSETS[raw.target_pad])[:2]
        home = scene.table_point(scene.RETURN_PAD_OFFSET)[:2]

        def wiped_and_clear():
            # the dirt is wiped and the sponge lifted off it (robot 1's wipe phases stay low)
            return (
                raw.coverage() >= scene.COVERAGE_SUCCESS
                and raw.sponge_pos()[2] > scene.SPONGE_REST_Z + SPONGE_CLEAR
            )

        hold = [
            Phase(
                "hold_tray",
                lambda: tray._tray_goal(wait_pad, 0.004),
                grip=CLOSE,
                until=wiped_and_clear,
                timeout=600,
            )
        ]
        approach = tray.pick() + tray.place(wait_pad, release=False)
        for phase in approach:
            phase.speed *= self.pace[0]
        self.arms[0].extend(
            approach
            + hold
            + [Phase("lift_again", lambda: tray._tray_goal(wait_pad, CARRY_LIFT), grip=CLOSE, tol=0.02)]
            + tray.place(home, prefix="return_")
        )
        approach = sponge.pick()
        for phase in approach:
            phase.speed *= self.pace[1]
        self.arms[1].extend(
            approach
            + sponge.wait(lambda: scene.tray_clear_of_dirt(raw.tray_pos(), margin=0.01))
            + sponge.wipe()
            + sponge.place()
        )


EXPERTS = {PLACE_RETURN: PlaceReturnExpert, WIPE_RETURN: WipeReturnExpert, COLLAB_TASK: PlaceWipeExpert}


def make_expert(env) -> Expert:
    """The scripted expert for an AlterEnv's task."""
    return EXPERTS[env.task](env)
