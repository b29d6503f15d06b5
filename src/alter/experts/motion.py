"""Waypoint motion for one arm: phases of Cartesian targets turned into OSC delta-pose actions.

A phase names a world-frame target for the grip site (a function of the privileged simulator state,
re-evaluated every step), a gripper command, and when it ends: when the grip site is within `tol` of
the target (and `settle` steps have passed there), when `until` holds, or after `timeout` steps.
Actions are expressed in the arm's own base frame, like a policy's.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from alter.envs.observations import agent_frame

POS_SCALE = 0.05  # m per unit action (robosuite OSC output_max)
ROT_SCALE = 0.5  # rad per unit action
# The bases stand 0.835 m from the table centre: a straight top-down grasp cannot reach it, so the
# scripted grasps tilt the fingers forward (about the base's y axis, the fingers' closing axis stays
# world-horizontal) by this much and keep that orientation for the whole episode, so a held object
# is never tilted.
GRASP_PITCH = 0.8  # rad
GAIN = 1.5
STILL = 0.002  # m per step: "stopped" for phases that must not overshoot (before a descent)
OPEN, CLOSE = -1.0, 1.0


@dataclass
class Phase:
    name: str
    target: Callable[[], np.ndarray]  # world position of the grip site
    grip: float = OPEN
    tol: float = 0.01
    settle: int = 0  # extra steps to stay once within tol (e.g. while the fingers close)
    timeout: int = 120
    speed: float = 1.0  # cap on the position action's magnitude
    still: bool = False  # also wait until the grip site has (nearly) stopped moving
    until: Callable[[], bool] | None = None  # replaces the distance test when given
    on_end: Callable[[], None] | None = None
    precise: bool = False  # a final placing phase: demo noise is scaled by `precise_noise` here


def snap_rotation(mat) -> np.ndarray:
    """Nearest signed permutation matrix (the axis-aligned orientation a scripted grasp keeps)."""
    m = np.asarray(mat)
    out = np.zeros((3, 3))
    used = set()
    for row in np.argsort(-np.max(np.abs(m), axis=1)):
        col = max((c for c in range(3) if c not in used), key=lambda c: abs(m[row, c]))
        used.add(col)
        out[row, col] = np.sign(m[row, col])
    return out


def rotation_error(target, current) -> np.ndarray:
    """Axis-angle vector of target @ current.T (the rotation that takes current to target)."""
    r = np.asarray(target) @ np.asarray(current).T
    angle = np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))
    if angle < 1e-6:
        return np.zeros(3)
    axis = np.array((r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1])) / (2.0 * np.sin(angle))
    return axis * angle


class ArmScript:
    """Runs a list of phases for one agent of an AlterScene env; `act()` gives its 7-D action."""

    def __init__(self, env, agent: int, gain: float = GAIN, pitch: float = GRASP_PITCH):
        self.env = env  # the robosuite-level env (privileged state)
        self.agent = agent
        self.gain = gain
        self.frame = agent_frame(env, agent)
        c, s = np.cos(-pitch), np.sin(-pitch)
        tilt = np.array(((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c)))
        self.orientation = tilt @ snap_rotation(self.frame.mat(env.eef_mat(agent)))
        self.phases: list[Phase] = []
        self.index = 0
        self.steps_in_phase = 0
        self.settled = 0
        self.grip = OPEN
        self.last_eef = env.eef_pos(agent)

    def extend(self, phases) -> None:
        self.phases.extend(phases)

    def replan(self, phases) -> None:
        """Replace the current phase and all that follow with `phases` (a recovery)."""
        self.phases = self.phases[: self.index] + list(phases)
        self.steps_in_phase = 0
        self.settled = 0

    def pinned(self):
        """A target that stays where the grip site is when the phase first asks for it (release, let go)."""
        held = []

        def here() -> np.ndarray:
            if not held:
                held.append(self.env.eef_pos(self.agent))
            return held[0]

        return here

    def pad_offset(self) -> np.ndarray:
        """Grip site minus finger-pad midpoint: add it to an object point to grasp that point."""
        return self.env.eef_pos(self.agent) - self.env.pad_midpoint(self.agent)

    @property
    def done(self) -> bool:
        return self.index >= len(self.phases)

    @property
    def phase_name(self) -> str:
        return "done" if self.done else self.phases[self.index].name

    @property
    def precise(self) -> bool:
        """Whether the current phase (the one the last `act()` ran) is a precise placing phase."""
        return not self.done and self.phases[self.index].precise

    def _advance(self) -> None:
        phase = self.phases[self.index]
        if phase.on_end is not None:
            phase.on_end()
        self.index += 1
        self.steps_in_phase = 0
        self.settled = 0

    def act(self) -> np.ndarray:
        eef = self.env.eef_pos(self.agent)
        moving = np.linalg.norm(eef - self.last_eef) > STILL
        self.last_eef = eef
        while not self.done:
            phase = self.phases[self.index]
            target = phase.target()
            self.grip = phase.grip
            if phase.until is not None:
                finished = phase.until()
            else:
                close = np.linalg.norm(target - eef) < phase.tol and not (phase.still and moving)
                self.settled = self.settled + 1 if close else 0
                finished = close and self.settled > phase.settle
            if finished or self.steps_in_phase >= phase.timeout:
                self._advance()
                continue
            break
        if self.done:
            return np.concatenate([np.zeros(6), [self.grip]])
        self.steps_in_phase += 1
        delta = self.frame.rot.T @ (target - eef)
        pos = self.gain * delta / POS_SCALE
        norm = np.linalg.norm(pos)
        if norm > phase.speed:
            pos *= phase.speed / norm
        rot = rotation_error(self.orientation, self.frame.mat(self.env.eef_mat(self.agent))) / ROT_SCALE
        return np.concatenate([pos, np.clip(rot, -1.0, 1.0), [self.grip]])
