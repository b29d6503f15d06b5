"""Simulator speed: env steps/s, render ms per frame, reset ms, and the raw-physics bound.

Steps are timed on scripted-expert episodes (realistic contacts), restarting episodes as needed,
after an untimed warm-up, in ROUNDS rounds (medians). The physics bound is mujoco.mj_step alone on
the same model and the same recorded states, expressed in env steps/s
(mj_step calls per second / substeps per env step); physics_bound_fraction is how much of it
the env step reaches. `robosuite_loop_steps_per_s` runs robosuite's own MujocoEnv.step on the same
scene for comparison with our lean step loop.
"""

import os
import platform
import time
from statistics import median

import mujoco
import numpy as np
from robosuite import macros

from alter.envs import TASKS, make, scene
from alter.envs.control import full_mass_matrix
from alter.experts import make_expert
from alter.provenance import package_versions
from alter.study import COLLAB_TASK, PLACE_RETURN, ROBOT, WIPE_RETURN

SUBSTEPS = round(1.0 / scene.CONTROL_FREQ / macros.SIMULATION_TIMESTEP)


def _timed_steps(env, steps: int, seed: int = 0, step_fn=None, record=None, every=None) -> float:
    """Env steps/s over `steps` expert-driven steps (time spent inside env.step only). `record`, a
    list, receives (qpos, qvel, ctrl) before every step for the physics bound; `every` = (n, fn)
    calls fn(the last n recorded states) after every n steps, outside the timing."""
    expert = make_expert(env)
    env.reset(seed=seed, mode=0)
    expert.reset()
    elapsed, done, episode = 0.0, False, 0
    data = env.env.sim.data
    for _ in range(steps):
        if done or expert.done:
            episode += 1
            env.reset(seed=seed + episode, mode=episode % len(env.modes))
            expert.reset()
        actions = expert.act()
        if record is not None:
            record.append((data.qpos.copy(), data.qvel.copy(), data.ctrl.copy()))
        start = time.perf_counter()
        if step_fn is None:
            _, done, _ = env.step(actions)
        else:
            done = step_fn(env, actions)
        elapsed += time.perf_counter() - start
        if every is not None and record is not None and len(record) % every[0] == 0:
            every[1](record[-every[0] :])
    return steps / elapsed


def _robosuite_step(env, actions) -> bool:
    """robosuite's own step loop (MujocoEnv.step: per-substep observable updates, robot.control)."""
    from robosuite.environments.base import MujocoEnv

    MujocoEnv.step(env.env, np.clip(np.concatenate(actions), -1, 1))
    env.env.update_wipe()
    return False


def _render_ms(env, size: int, frames: int = 30) -> float:
    camera = env.cameras[0]
    env.render(camera, size)  # context creation and first upload are not per-frame costs
    start = time.perf_counter()
    for _ in range(frames):
        env.render(camera, size)
    return 1000.0 * (time.perf_counter() - start) / frames


def _reset_ms(env, n: int = 10) -> float:
    start = time.perf_counter()
    for i in range(n):
        env.reset(seed=i)
    return 1000.0 * (time.perf_counter() - start) / n


def _physics_bound(env, states) -> float:
    """mujoco.mj_step alone from the recorded states of the timed episodes, in env steps/s."""
    raw = env.env
    model = raw.sim.model._model
    data = mujoco.MjData(model)
    per_step = round(raw.control_timestep / raw.model_timestep)
    elapsed = 0.0
    for qpos, qvel, ctrl in states:
        data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, ctrl
        start = time.perf_counter()
        for _ in range(per_step):
            mujoco.mj_step(model, data)
        elapsed += time.perf_counter() - start
    return len(states) / elapsed


def _step_parts_ms(env, states, steps_per_s: float) -> dict:
    """Where an env step's time goes (ms per env step), replayed on the recorded states. First the
    per-substep loop in Python (TaskEnv.step with compiled_substeps off: mj_step1, the dense mass
    matrix, every arm's OSC torques, mj_step2), each part under its own clock: `physics` (mj_step1 +
    mj_step2), `mass_matrix` (full_mass_matrix), `arm_controllers` (ArmTorques.apply: the Jacobians
    and the compiled kernel). Then, on the same states, `substep_loop`: the env's own path, the first
    substep in Python and the others in one compiled call (ArmGroup.later_substeps), timed whole;
    `rest` is the measured step time less it (the first substep's goal, the observations, the
    wiping, success and sub-goal checks)."""
    env.step([np.zeros(7)] * env.n_agents)  # the arms' controllers (rebuilt at every reset) get a goal
    raw = env.env
    model, data = raw.sim.model._model, raw.sim.data._data
    per_step = round(raw.control_timestep / raw.model_timestep)
    mass = np.zeros((model.nv, model.nv))
    clock = time.perf_counter
    physics = mass_matrix = arms = loop = 0.0
    for qpos, qvel, ctrl in states:
        data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, ctrl
        mujoco.mj_forward(model, data)
        for _ in range(per_step):
            t0 = clock()
            mujoco.mj_step1(model, data)
            t1 = clock()
            full_mass_matrix(raw.sim, mass)
            t2 = clock()
            for arm in raw._arms:
                arm.apply(mass, data.ctrl)
            t3 = clock()
            mujoco.mj_step2(model, data)
            t4 = clock()
            physics += (t1 - t0) + (t4 - t3)
            mass_matrix += t2 - t1
            arms += t3 - t2
    group = raw._arm_group if raw.compiled_substeps else None
    for qpos, qvel, ctrl in states if group is not None else ():
        data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, ctrl
        mujoco.mj_forward(model, data)
        t0 = clock()
        mujoco.mj_step1(model, data)
        full_mass_matrix(raw.sim, mass)
        for arm in raw._arms:
            arm.apply(mass, data.ctrl)
        mujoco.mj_step2(model, data)
        group.later_substeps(raw.sim, per_step - 1, mass)
        loop += clock() - t0
    if group is None:  # the Python loop is the env's own path
        loop = physics + mass_matrix + arms
    out = {"physics": physics, "mass_matrix": mass_matrix, "arm_controllers": arms, "substep_loop": loop}
    out = {name: 1e3 * total / len(states) for name, total in out.items()}
    out["step"] = 1e3 / steps_per_s
    out["rest"] = out["step"] - out["substep_loop"]
    return out


ROUNDS = 3  # the step loop, its physics bound and the step's parts, measured side by side this often
WARMUP_STEPS = 50
BOUND_BLOCK = 20  # the physics bound runs on each block of this many recorded steps right after it


def _step_rounds(env, steps: int, rounds: int = ROUNDS) -> dict:
    """The env's steps/s, the physics bound on the same states and the step's parts, in `rounds`
    rounds after an untimed warm-up (the first steps of a process load the arms' compiled kernels
    and touch fresh memory: 209 steps/s against 276-378 afterwards, docs/measurements.md). Each figure
    is the median over the rounds; the fraction is the median of each round's own ratio. Within a
    round the bound is timed on every BOUND_BLOCK recorded steps right after they ran, so that a
    machine whose speed drifts (by up to 1.5x within a minute here) still compares neighbours."""
    _timed_steps(env, WARMUP_STEPS)
    per_round = []
    for _ in range(rounds):
        states, bound_s = [], []

        def bound_block(block, seconds=bound_s):
            seconds.append(len(block) / _physics_bound(env, block))

        rate = _timed_steps(env, steps, record=states, every=(BOUND_BLOCK, bound_block))
        rest = len(states) % BOUND_BLOCK
        if rest:
            bound_block(states[-rest:])
        bound = len(states) / sum(bound_s)
        per_round.append((rate, bound, _step_parts_ms(env, states, rate)))
    parts = {name: median([p[name] for _, _, p in per_round]) for name in per_round[0][2]}
    return {
        "steps_per_s": median([rate for rate, _, _ in per_round]),
        "physics_bound_steps_per_s": median([bound for _, bound, _ in per_round]),
        "physics_bound_fraction": median([rate / bound for rate, bound, _ in per_round]),
        "step_parts_ms": parts,
        "rounds": rounds,
    }


def benchmark_task(task: str, robot: str, steps: int, image_size: int) -> dict:
    out = {}
    env = make(task, robot=robot)
    try:
        out["reset_ms"] = _reset_ms(env)
        out.update(_step_rounds(env, steps))
        out["robosuite_loop_steps_per_s"] = _timed_steps(env, steps, step_fn=_robosuite_step)
        out["render_ms_per_frame"] = _render_ms(env, image_size)
        out["n_agents"] = env.n_agents
    finally:
        env.close()
    env = make(task, robot=robot, obs=("state", "rgb"), image_size=image_size)
    try:
        out["steps_per_s_with_images"] = _timed_steps(env, max(steps // 2, 1))
    finally:
        env.close()
    env = make(task, robot=robot, lowpoly=False)  # fast scene, the arms' full visual meshes
    try:
        _timed_steps(env, 20)  # the same kind of state as the timed frames above
        out["fullmesh_render_ms_per_frame"] = _render_ms(env, image_size)
    finally:
        env.close()
    env = make(task, robot=robot, fast_render=False)
    try:
        out["stock_render_ms_per_frame"] = _render_ms(env, image_size)
    finally:
        env.close()
    out["substeps_per_step"] = SUBSTEPS
    return out


def benchmark(robot: str = ROBOT, tasks=TASKS, steps: int = 200, image_size: int = scene.IMAGE_SIZE) -> dict:
    start = time.perf_counter()
    report = {
        "robot": robot,
        "image_size": image_size,
        "steps_timed": steps,
        "control_freq": scene.CONTROL_FREQ,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "mujoco_gl": os.environ.get("MUJOCO_GL"),
        },
        "versions": package_versions(),
        "tasks": {task: benchmark_task(task, robot, steps, image_size) for task in tasks},
    }
    report["wall_s"] = time.perf_counter() - start
    return report


SAMPLE_FRAME_STEPS = {PLACE_RETURN: 20, WIPE_RETURN: 20, COLLAB_TASK: 110}


def _expert_mid_episode(task: str, steps: int, robot: str, **make_kwargs):
    """A new env of `task` after `steps` expert steps from seed 0, mode 0 (the caller closes it)."""
    env = make(task, robot=robot, **make_kwargs)
    expert = make_expert(env)
    env.reset(seed=0, mode=0)
    expert.reset()
    for _ in range(steps):
        env.step(expert.act())
    return env


def write_sample_frames(out_dir, size: int = 256, robot: str = ROBOT) -> list[str]:
    """One PNG per task and shoulder camera, mid-episode (expert driving): docs/frames/."""
    from pathlib import Path

    import imageio.v2 as imageio

    from alter.io import atomic_path

    written = []
    for task, steps in SAMPLE_FRAME_STEPS.items():
        env = _expert_mid_episode(task, steps, robot)
        try:
            for agent, camera in enumerate(env.cameras):
                path = Path(out_dir) / f"{task}_agent{agent}.png"
                with atomic_path(path) as tmp:
                    imageio.imwrite(tmp, env.render(camera, size))
                written.append(str(path))
        finally:
            env.close()
    return written


def write_render_comparison(out_dir, size: int = 128, robot: str = ROBOT) -> list[str]:
    """One PNG per task: agent 0's shoulder frame from the stock scene, the fast scene with the
    arms' full meshes, and the fast scene as rendered (low-poly arms), side by side, same state."""
    from pathlib import Path

    import imageio.v2 as imageio

    from alter.io import atomic_path

    written = []
    for task, steps in SAMPLE_FRAME_STEPS.items():
        panels = []
        for kwargs in ({"fast_render": False}, {"lowpoly": False}, {}):
            env = _expert_mid_episode(task, steps, robot, **kwargs)
            try:
                panels.append(env.render(env.cameras[0], size))
            finally:
                env.close()
        path = Path(out_dir) / f"{task}_render_{size}.png"
        with atomic_path(path) as tmp:
            imageio.imwrite(tmp, np.concatenate(panels, axis=1))
        written.append(str(path))
    return written
