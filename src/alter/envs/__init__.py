"""Simulated tasks of ALTER (robosuite 1.5 + MuJoCo), behind one small multi-agent API.

    env = alter.envs.make(task, robot="Kinova3", obs=("state",), image_size=84, seed=None,
                          max_steps=None, control_freq=20, fast_render=True, lowpoly=None)
    obs_list = env.reset(seed=S, mode=M)         # one dict per agent; M: index or name in env.modes
    obs_list, done, info = env.step(actions)      # actions: one float array of shape (7,) per agent
    done, info = env.advance(actions)             # the same step without forming observations;
    obs_list = env.observe()                      #   observe the current state when they are needed
    env.success(); env.subgoals(); env.n_agents; env.modes; env.max_steps; env.close()

Tasks ("place_return", "wipe_return": one agent; "place_wipe": two agents):
- place_return: PlaceReturn, a robot in robot 0's slot moves the tray centre -> pad 0/1 (forward) or
  pad 0/1 -> return pad (backward); modes forward_pad0, forward_pad1, backward_pad0, backward_pad1.
- wipe_return: WipeReturn, a robot in robot 1's slot picks the sponge, wipes the dirt and puts the
  sponge on its pad; modes side0, side1 (the sponge's spawn side).
- place_wipe: TwoArmPlaceWipe, both at once, coordinated; modes pad{0,1}_side{0,1}.

Robots: "Kinova3" (default, with robosuite's Panda gripper) or "XArm7"; docs/simulation.md says why.

Actions: per agent [dx, dy, dz, dax, day, daz, grip] in [-1, 1] (clipped): robosuite's OSC delta pose
in THAT robot's own base frame (scaled by 0.05 m and 0.5 rad per step), grip +1 closes, -1 opens.

Observations: per agent a dict with ONLY that agent's sensors, all in its own base frame:
- "state": float32 (observations.STATE_DIM,), fixed layout observations.STATE_FIELDS in every task:
  what its shoulder camera could see (tray and sponge poses, pads, the 40-tile dirt mask); an absent
  object is all zeros, present flag included;
- "proprio": float32 (observations.PROPRIO_DIM,): its end-effector pose and finger gap;
- "rgb": uint8 (image_size, image_size, 3), right side up, from its shoulder camera (when requested).
No partner index, partner-present flag or anything from the partner's joints or sensors.

Episodes: `done` is True on success or when env.max_steps steps have run (default 1,800, the paper's
cap). `info` holds success, reward (1.0 on success, else 0.0), coverage and t. reset(seed=S) with the
same S (and mode) gives the same initial state, and the same actions give the same trajectory.
Without a mode, the mode is drawn from the seed; without a seed, one is drawn from make(seed=...).

The wrapped robosuite env is `env.env` (privileged state for the scripted experts); `env.render`,
`env.flat_state` and `env.replay_state` serve videos and the episode store.
"""

import logging

# robosuite warns on import about files and optional packages this project does not use (a private
# macros file, robosuite_models, the GR1 robot's IK); those five lines would precede every message of
# the CLI, whose errors are one line. Every other robosuite message still gets through.
_IMPORT_NOISE = (
    "No private macro file found",
    "It is recommended to use a private macro file",
    "To setup, run:",
    "Could not import robosuite_models",
    "Could not load the mink-based whole-body IK",
)


class _DropImportNoise(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.getMessage()).startswith(_IMPORT_NOISE)


logging.getLogger("robosuite_logs").addFilter(_DropImportNoise())

from alter.envs.observations import PROPRIO_DIM, STATE_DIM, STATE_FIELDS  # noqa: E402
from alter.envs.tasks import ENV_CLASSES, PlaceReturn, TwoArmPlaceWipe, WipeReturn  # noqa: E402
from alter.envs.wrapper import AlterEnv  # noqa: E402
from alter.study import ROBOT, TASKS  # noqa: E402


def make(
    task: str,
    robot: str = ROBOT,
    obs=("state",),
    image_size: int = 84,
    seed: int | None = None,
    max_steps: int | None = None,
    control_freq: int = 20,
    fast_render: bool = True,
    lowpoly: bool | None = None,
) -> AlterEnv:
    """Build the task's environment (see the module docstring); `lowpoly` (default: fast_render)
    renders the arms from simplified visual meshes (alter.envs.meshes)."""
    return AlterEnv(
        task,
        robot=robot,
        obs=obs,
        image_size=image_size,
        seed=seed,
        max_steps=max_steps,
        control_freq=control_freq,
        fast_render=fast_render,
        lowpoly=lowpoly,
    )


__all__ = [
    "ENV_CLASSES",
    "PROPRIO_DIM",
    "STATE_DIM",
    "STATE_FIELDS",
    "TASKS",
    "AlterEnv",
    "PlaceReturn",
    "TwoArmPlaceWipe",
    "WipeReturn",
    "make",
]
