"""A lean per-substep OSC torque loop with robosuite's arithmetic (the env step's hot path).

robosuite computes a robot's torques at every 2 ms physics substep through ~40 Python calls per arm
(controller bookkeeping, name lookups, two Jacobian calls per site, a second base-pose lookup, the
gripper controller). Only the OSC law itself depends on the substep's state; the goal is set once per
control step. `ArmTorques.policy_substep` (the first substep of a control step) computes the goal from
the delta-pose action as robosuite's OperationalSpaceController.set_goal does (input clipping and
scaling, base frame, "achieved" goal update) and the gripper command as robosuite's gripper model and
SimpleGripController do, then the torques, in one compiled call (policy_torques); robosuite's own
code remains as `policy_substep_reference`. The other substeps evaluate the OSC law with the same
operations in one compiled call (osc_law), reusing robosuite's orientation_error; the operational-space
matrices come from fast_opspace_matrices (Cholesky solves, plain SPD inverses while well conditioned,
robosuite's pinv-based opspace_matrices otherwise), and apply_reference keeps robosuite's kernels.
tests/test_envs.py checks that trajectories agree with robosuite's FixedBaseRobot.control to float
rounding.
"""

import ctypes
from pathlib import Path

import mujoco
import numba
import numpy as np
import robosuite.utils.transform_utils as T
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from robosuite.controllers.composite.composite_controller import CompositeController
from robosuite.controllers.parts.arm.osc import OperationalSpaceController
from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error

from alter.logs import LOG

# Above this 1-norm condition number of J M^-1 J^T the fast kernel hands over to robosuite's pinv path:
# below it no singular value is near pinv's rcond cut-off (1e-15) and the plain inverse agrees with
# pinv to about cond * eps.
OPSPACE_COND_MAX = 1e6


@numba.njit(cache=True)
def _cholesky(a):
    """Lower Cholesky factor of a symmetric matrix (its lower triangle is read); ok is False when a
    pivot is not positive (not numerically positive definite)."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0:
            return low, False
        d = np.sqrt(d)
        low[j, j] = d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            low[i, j] = s / d
    return low, True


@numba.njit(cache=True)
def _cholesky_solve(low, b):
    """x with (L L^T) x = b for each column of b, in place of a copy of b."""
    n = low.shape[0]
    x = b.copy()
    for c in range(x.shape[1]):
        for i in range(n):
            s = x[i, c]
            for k in range(i):
                s -= low[i, k] * x[k, c]
            x[i, c] = s / low[i, i]
        for i in range(n - 1, -1, -1):
            s = x[i, c]
            for k in range(i + 1, n):
                s -= low[k, i] * x[k, c]
            x[i, c] = s / low[i, i]
    return x


@numba.njit(cache=True)
def _spd_inverse(a):
    """Inverse of a symmetric positive definite matrix and its 1-norm condition number (inf when
    the Cholesky factorisation fails)."""
    n = a.shape[0]
    low, ok = _cholesky(a)
    if not ok:
        return np.zeros((n, n)), np.inf
    inv = _cholesky_solve(low, np.eye(n))
    norm_a = 0.0
    norm_inv = 0.0
    for c in range(n):
        sa = 0.0
        si = 0.0
        for r in range(n):
            sa += abs(a[r, c])
            si += abs(inv[r, c])
        norm_a = max(norm_a, sa)
        norm_inv = max(norm_inv, si)
    return inv, norm_a * norm_inv


@numba.njit(cache=True)
def fast_opspace_matrices(mass_matrix, j_full, split):
    """robosuite's opspace_matrices(mass_matrix, j_full, j_full[:3], j_full[3:]) via Cholesky
    solves: M^-1 J^T from a factorisation of M, the lambdas as SPD inverses of J M^-1 J^T and its
    3x3 diagonal blocks (which are exactly robosuite's J_pos/J_ori products). lambda_pos and
    lambda_ori are only formed when `split` (the uncoupled law); otherwise they are zeros. When M or
    J M^-1 J^T is not safely positive definite (condition above OPSPACE_COND_MAX) it returns
    robosuite's kernel's result. The last value says whether the fast path was taken."""
    n = mass_matrix.shape[0]
    m = j_full.shape[0]
    low, ok = _cholesky(mass_matrix)
    if ok:
        minv_jt = _cholesky_solve(low, np.ascontiguousarray(j_full.T))  # M^-1 J^T, n x m
        a = np.zeros((m, m))
        for r in range(m):
            for c in range(r + 1):
                s = 0.0
                for k in range(n):
                    s += j_full[r, k] * minv_jt[k, c]
                a[r, c] = s
                a[c, r] = s
        lambda_full, cond = _spd_inverse(a)
        ok = cond < OPSPACE_COND_MAX
    if not ok:
        lf, lp, lo, ns = opspace_matrices(
            mass_matrix, j_full, np.ascontiguousarray(j_full[:3]), np.ascontiguousarray(j_full[3:])
        )
        # C-ordered copies, so both branches return one array type (robosuite's may be Fortran-ordered)
        return (np.ascontiguousarray(lf), np.ascontiguousarray(lp), np.ascontiguousarray(lo),
                np.ascontiguousarray(ns), False)  # fmt: skip
    if split:
        # principal blocks of an SPD matrix are no worse conditioned than the matrix
        lambda_pos = _spd_inverse(np.ascontiguousarray(a[:3, :3]))[0]
        lambda_ori = _spd_inverse(np.ascontiguousarray(a[3:, 3:]))[0]
    else:
        lambda_pos = np.zeros((3, 3))
        lambda_ori = np.zeros((3, 3))
    # nullspace matrix I - (M^-1 J^T lambda) J
    jbar = np.zeros((n, m))
    for r in range(n):
        for c in range(m):
            s = 0.0
            for k in range(m):
                s += minv_jt[r, k] * lambda_full[k, c]
            jbar[r, c] = s
    nullspace = np.eye(n)
    for r in range(n):
        for c in range(n):
            s = 0.0
            for k in range(m):
                s += jbar[r, k] * j_full[k, c]
            nullspace[r, c] -= s
    return lambda_full, lambda_pos, lambda_ori, nullspace, True


@numba.njit(cache=True)
def fast_nullspace_torques(mass_matrix, nullspace_matrix, initial_joint, joint_pos, joint_vel):
    """robosuite's nullspace_torques (joint_kp 10, critically damped) as plain loops."""
    n = mass_matrix.shape[0]
    kp = 10.0
    kv = np.sqrt(kp) * 2
    err = np.empty(n)
    for i in range(n):
        err[i] = kp * (initial_joint[i] - joint_pos[i]) - kv * joint_vel[i]
    pose = np.zeros(n)
    for r in range(n):
        s = 0.0
        for c in range(n):
            s += mass_matrix[r, c] * err[c]
        pose[r] = s
    out = np.zeros(n)
    for c in range(n):
        s = 0.0
        for r in range(n):
            s += nullspace_matrix[r, c] * pose[r]
        out[c] = s
    return out


@numba.njit(cache=True)
def osc_law(jacp, jacr, cjacp, cjacr, qvel, qpos, qvel_index, qpos_index, mass_matrix_full, origin_pos,
            origin_ori, ref_pos, ref_ori, goal_pos, goal_ori, kp, kd, initial_joint, bias, uncoupling,
            reference=False):  # fmt: skip
    """robosuite's OperationalSpaceController.run_controller (fixed impedance, base input frame, no
    interpolator) on the current substep's kinematics, in one compiled call. The operational-space
    matrices come from fast_opspace_matrices, or from robosuite's own kernels when `reference`."""
    n = qvel_index.shape[0]
    j_pos = np.empty((3, n))
    j_ori = np.empty((3, n))
    mass_matrix = np.empty((n, n))
    joint_pos = np.empty(n)
    joint_vel = np.empty(n)
    for a in range(n):
        ia = qvel_index[a]
        for r in range(3):
            j_pos[r, a] = jacp[r, ia]
            j_ori[r, a] = jacr[r, ia]
        for b in range(n):
            mass_matrix[a, b] = mass_matrix_full[ia, qvel_index[b]]
        joint_pos[a] = qpos[qpos_index[a]]
        joint_vel[a] = qvel[ia]
    j_full = np.vstack((j_pos, j_ori))
    ref_pos_vel = np.dot(jacp, qvel)
    ref_ori_vel = np.dot(jacr, qvel)
    desired_world_pos = origin_pos + np.dot(origin_ori, goal_pos)
    desired_world_ori = np.dot(origin_ori, goal_ori)
    ori_error = orientation_error(desired_world_ori, ref_ori)
    position_error = desired_world_pos - ref_pos
    vel_pos_error = -(ref_pos_vel - np.dot(cjacp, qvel))
    desired_force = position_error * kp[0:3] + vel_pos_error * kd[0:3]
    vel_ori_error = -(ref_ori_vel - np.dot(cjacr, qvel))
    desired_torque = ori_error * kp[3:6] + vel_ori_error * kd[3:6]
    if reference:
        # C-ordered (value-exact) copies, so both branches give np.dot one array type
        lf, lp, lo, ns = opspace_matrices(mass_matrix, j_full, j_pos, j_ori)
        lambda_full, lambda_pos = np.ascontiguousarray(lf), np.ascontiguousarray(lp)
        lambda_ori, nullspace_matrix = np.ascontiguousarray(lo), np.ascontiguousarray(ns)
    else:
        lambda_full, lambda_pos, lambda_ori, nullspace_matrix, _ = fast_opspace_matrices(
            mass_matrix, j_full, uncoupling
        )
    if uncoupling:
        wrench = np.concatenate((np.dot(lambda_pos, desired_force), np.dot(lambda_ori, desired_torque)))
    else:
        wrench = np.dot(lambda_full, np.concatenate((desired_force, desired_torque)))
    torques = np.dot(j_full.T, wrench) + bias
    if reference:
        torques += nullspace_torques(mass_matrix, nullspace_matrix, initial_joint, joint_pos, joint_vel)
    else:
        torques += fast_nullspace_torques(mass_matrix, nullspace_matrix, initial_joint, joint_pos, joint_vel)
    return torques


@numba.njit(cache=True)
def clipped_osc_torques(jacp, jacr, cjacp, cjacr, qvel, qpos, qvel_index, qpos_index, mass_matrix_full,
                        site_xpos, site_xmat, center_site, ref_site, goal_pos, goal_ori, kp, kd, initial_joint,
                        qfrc_bias, uncoupling, low, high, ctrl, arm_act, grip_act, grip_ctrl):  # fmt: skip
    """One arm's substep in a single compiled call: osc_law on the site poses and bias forces read
    from the full MuJoCo arrays, clipped to the actuator range (as np.clip) and written into `ctrl`
    with the gripper command. The same numbers as ArmTorques.apply_reference, fewer Python calls."""
    bias = np.empty(qvel_index.shape[0])
    for a in range(qvel_index.shape[0]):
        bias[a] = qfrc_bias[qvel_index[a]]
    torques = osc_law(jacp, jacr, cjacp, cjacr, qvel, qpos, qvel_index, qpos_index, mass_matrix_full,
                      site_xpos[center_site], site_xmat[center_site].reshape(3, 3), site_xpos[ref_site],
                      site_xmat[ref_site].reshape(3, 3), goal_pos, goal_ori, kp, kd, initial_joint, bias,
                      uncoupling)  # fmt: skip
    for a in range(arm_act.shape[0]):
        ctrl[arm_act[a]] = min(max(torques[a], low[a]), high[a])
    for g in range(grip_act.shape[0]):
        ctrl[grip_act[g]] = grip_ctrl[g]


@numba.njit(cache=True)
def axisangle_matrix(rotvec):
    """Rotation matrix of an axis-angle vector through robosuite's axisangle2quat and (compiled)
    quat2mat, whose float32 arithmetic it inherits."""
    angle = np.linalg.norm(rotvec)
    quat = np.zeros(4)  # x, y, z, w
    if angle == 0.0:
        quat[3] = 1.0
    else:
        for i in range(3):
            quat[i] = rotvec[i] / angle * np.sin(angle / 2.0)
        quat[3] = np.cos(angle / 2.0)
    return T.quat2mat(quat)


@numba.njit(cache=True)
def delta_pose_goal(action, in_min, in_max, scale, in_mid, out_mid, origin_pos, origin_ori, ref_pos, ref_ori):
    """OSC goal (position, orientation) in the base frame from a 6-D delta-pose action: clip to the
    input range, map linearly to the output range, add to the achieved pose seen from the base."""
    delta = np.empty(6)
    for i in range(6):
        delta[i] = (min(max(action[i], in_min[i]), in_max[i]) - in_mid[i]) * scale[i] + out_mid[i]
    # inverse base pose applied to the site pose (4x4 homogeneous product, as robosuite forms it)
    base_inv = np.eye(4)
    base_inv[:3, :3] = origin_ori.T
    base_inv[:3, 3] = -np.dot(origin_ori.T, origin_pos)
    site = np.eye(4)
    site[:3, :3] = ref_ori
    site[:3, 3] = ref_pos
    in_base = np.dot(base_inv, site)
    goal_pos = in_base[:3, 3] + delta[0:3]
    goal_ori = np.dot(axisangle_matrix(delta[3:6]), np.ascontiguousarray(in_base[:3, :3]))
    return goal_pos, goal_ori


@numba.njit(cache=True)
def policy_torques(jacp, jacr, cjacp, cjacr, qvel, qpos, qvel_index, qpos_index, mass_matrix_full,
                   site_xpos, site_xmat, center_site, ref_site, arm_action, in_min, in_max, scale, in_mid,
                   out_mid, kp, kd, initial_joint, qfrc_bias, uncoupling, low, high, ctrl, arm_act,
                   grip_cmd, grip_in_min, grip_in_max, grip_scale, grip_in_mid, grip_out_mid, grip_bias,
                   grip_weight, grip_low, grip_high, grip_act, grip_ctrl):  # fmt: skip
    """First substep of a control step in one compiled call: the OSC goal (delta_pose_goal), the
    gripper command (SimpleGripController's scaling of the gripper model's command, clipped to the
    actuator range, written into `grip_ctrl`) and clipped_osc_torques. Returns the goal."""
    goal_pos, goal_ori = delta_pose_goal(
        arm_action, in_min, in_max, scale, in_mid, out_mid, site_xpos[center_site],
        site_xmat[center_site].reshape(3, 3), site_xpos[ref_site], site_xmat[ref_site].reshape(3, 3),
    )  # fmt: skip
    for g in range(grip_ctrl.shape[0]):
        c = (min(max(grip_cmd[g], grip_in_min[g]), grip_in_max[g]) - grip_in_mid[g]) * grip_scale[g]
        v = grip_bias[g] + grip_weight[g] * (c + grip_out_mid[g])
        grip_ctrl[g] = min(max(v, grip_low[g]), grip_high[g])
    clipped_osc_torques(jacp, jacr, cjacp, cjacr, qvel, qpos, qvel_index, qpos_index, mass_matrix_full,
                        site_xpos, site_xmat, center_site, ref_site, goal_pos, goal_ori, kp, kd, initial_joint,
                        qfrc_bias, uncoupling, low, high, ctrl, arm_act, grip_act, grip_ctrl)  # fmt: skip
    return goal_pos, goal_ori


# --- MuJoCo's C API from compiled code: the later substeps of a control step in one call ---------


def _mujoco_functions() -> np.ndarray | None:
    """Addresses of mj_step1, mj_step2, mj_fullM and mj_jacSite in the MuJoCo library that the mujoco
    bindings loaded (dlopen returns the same handle), passed to the kernels at run time so that numba
    can cache them; None where no library file lies beside the bindings (the Python loop runs)."""
    found = sorted(Path(mujoco.__file__).parent.glob("libmujoco*.so*"))
    found += sorted(Path(mujoco.__file__).parent.glob("libmujoco*.dylib"))
    if not found:
        return None
    library = ctypes.CDLL(str(found[0]))
    names = ("mj_step1", "mj_step2", "mj_fullM", "mj_jacSite")
    return np.array([ctypes.cast(getattr(library, n), ctypes.c_void_p).value for n in names], dtype=np.uint64)


MUJOCO_FUNCTIONS = _mujoco_functions()
_I64, _I32 = ir.IntType(64), ir.IntType(32)


def _c_call(builder, address, arguments, argument_types):
    """Call the void C function at `address`; pointers travel as 64-bit integers (the x86-64 and
    AArch64 calling conventions pass both in the same registers)."""
    signature = ir.FunctionType(ir.VoidType(), argument_types)
    builder.call(builder.inttoptr(address, signature.as_pointer()), arguments)


@intrinsic
def _mj_model_data(typingctx, function, model, data):
    """function(const mjModel* m, mjData* d): mj_step1 or mj_step2."""

    def codegen(context, builder, signature, args):
        _c_call(builder, args[0], list(args[1:]), [_I64, _I64])
        return context.get_dummy_value()

    return types.void(types.uint64, types.uint64, types.uint64), codegen


@intrinsic
def _mj_full_m(typingctx, function, model, dst, qm):
    """mj_fullM(const mjModel* m, mjtNum* dst, const mjtNum* M)."""

    def codegen(context, builder, signature, args):
        _c_call(builder, args[0], list(args[1:]), [_I64, _I64, _I64])
        return context.get_dummy_value()

    return types.void(types.uint64, types.uint64, types.uint64, types.uint64), codegen


@intrinsic
def _mj_jac_site(typingctx, function, model, data, jacp, jacr, site):
    """mj_jacSite(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr, int site)."""

    def codegen(context, builder, signature, args):
        site_id = builder.trunc(args[5], _I32)
        _c_call(builder, args[0], [*args[1:5], site_id], [_I64, _I64, _I64, _I64, _I32])
        return context.get_dummy_value()

    return types.void(
        types.uint64, types.uint64, types.uint64, types.uint64, types.uint64, types.int64
    ), codegen


@numba.njit(cache=True)
def _substep_state(functions, model, data, mass_matrix_full, qm, jacobians, sites):
    """A substep's start: mj_step1, mj_fullM into `mass_matrix_full`, and every arm's two site
    Jacobians (they read positions only, so taking them before any arm's torques changes nothing)."""
    _mj_model_data(functions[0], model, data)
    _mj_full_m(functions[2], model, mass_matrix_full.ctypes.data, qm.ctypes.data)
    for a in range(jacobians.shape[0]):
        jac = jacobians[a]
        _mj_jac_site(functions[3], model, data, jac[0].ctypes.data, jac[1].ctypes.data, sites[a, 1])
        _mj_jac_site(functions[3], model, data, jac[2].ctypes.data, jac[3].ctypes.data, sites[a, 0])


@numba.njit(cache=True)
def later_substeps(functions, model, data, n_substeps, mass_matrix_full, qm, qvel, qpos, qfrc_bias, site_xpos,
                   site_xmat, ctrl, jacobians, sites, qvel_index, qpos_index, goal_pos, goal_ori, kp, kd,
                   initial_joint, uncoupling, low, high, arm_act, grip_act, grip_ctrl):  # fmt: skip
    """`n_substeps` substeps after a control step's first, in one compiled call: per substep mj_step1,
    mj_fullM into `mass_matrix_full`, every arm's two site Jacobians and clipped_osc_torques (as
    ArmTorques.apply), mj_step2: the calls of TaskEnv.step's Python loop in the same order, on the same
    buffers. `model` and `data` are the mjModel and mjData addresses, `functions` MUJOCO_FUNCTIONS;
    the arm arrays are stacked per arm (ArmGroup): jacobians (arms, 4, 3, nv) = jacp, jacr and the
    centre site's jacp, jacr; sites (arms, 2) = centre site, reference site."""
    for _ in range(n_substeps):
        _substep_state(functions, model, data, mass_matrix_full, qm, jacobians, sites)
        for a in range(jacobians.shape[0]):
            jac = jacobians[a]
            center, ref = sites[a, 0], sites[a, 1]
            clipped_osc_torques(jac[0], jac[1], jac[2], jac[3], qvel, qpos, qvel_index[a], qpos_index[a],
                                mass_matrix_full, site_xpos, site_xmat, center, ref, goal_pos[a], goal_ori[a],
                                kp[a], kd[a], initial_joint[a], qfrc_bias, uncoupling[a], low[a], high[a], ctrl,
                                arm_act[a], grip_act[a], grip_ctrl[a])  # fmt: skip
        _mj_model_data(functions[1], model, data)


@numba.njit(cache=True)
def control_substeps(functions, model, data, n_substeps, mass_matrix_full, qm, qvel, qpos, qfrc_bias, site_xpos,
                     site_xmat, ctrl, jacobians, sites, qvel_index, qpos_index, goal_pos, goal_ori, kp, kd,
                     initial_joint, uncoupling, low, high, arm_act, grip_act, grip_ctrl, arm_action, osc_scaling,
                     grip_cmd, grip_scaling, grip_bias, grip_weight, grip_low, grip_high):  # fmt: skip
    """A whole control step's `n_substeps` substeps in one compiled call: the first as
    ArmTorques.policy_substep (mj_step1, mj_fullM, every arm's Jacobians and policy_torques, whose goal
    lands in goal_pos / goal_ori and gripper command in grip_ctrl; mj_step2), then later_substeps.
    osc_scaling (arms, 5, 6) and grip_scaling (arms, 5, grippers) stack _scaling's five arrays."""
    _substep_state(functions, model, data, mass_matrix_full, qm, jacobians, sites)
    for a in range(jacobians.shape[0]):
        jac = jacobians[a]
        center, ref = sites[a, 0], sites[a, 1]
        o, g = osc_scaling[a], grip_scaling[a]
        pos, ori = policy_torques(jac[0], jac[1], jac[2], jac[3], qvel, qpos, qvel_index[a], qpos_index[a],
                                  mass_matrix_full, site_xpos, site_xmat, center, ref, arm_action[a], o[0], o[1],
                                  o[2], o[3], o[4], kp[a], kd[a], initial_joint[a], qfrc_bias, uncoupling[a], low[a],
                                  high[a], ctrl, arm_act[a], grip_cmd[a], g[0], g[1], g[2], g[3], g[4], grip_bias[a],
                                  grip_weight[a], grip_low[a], grip_high[a], grip_act[a], grip_ctrl[a])  # fmt: skip
        goal_pos[a] = pos
        goal_ori[a] = ori
    _mj_model_data(functions[1], model, data)
    later_substeps(functions, model, data, n_substeps - 1, mass_matrix_full, qm, qvel, qpos, qfrc_bias, site_xpos,
                   site_xmat, ctrl, jacobians, sites, qvel_index, qpos_index, goal_pos, goal_ori, kp, kd,
                   initial_joint, uncoupling, low, high, arm_act, grip_act, grip_ctrl)  # fmt: skip


def _scaling(ctrl):
    """A robosuite controller's input clip range and linear map to its output range, as arrays."""
    in_min = np.asarray(ctrl.input_min, dtype=np.float64)
    in_max = np.asarray(ctrl.input_max, dtype=np.float64)
    out_min = np.asarray(ctrl.output_min, dtype=np.float64)
    out_max = np.asarray(ctrl.output_max, dtype=np.float64)
    scale = np.abs(out_max - out_min) / np.abs(in_max - in_min)
    return in_min, in_max, scale, (in_max + in_min) / 2.0, (out_max + out_min) / 2.0


KERNEL_CACHE = Path(__file__).parent / "__pycache__"  # numba's cache=True files of this module
_ANNOUNCED = False


def uncompiled_kernels(cache: Path = KERNEL_CACHE) -> list[str]:
    """The compiled functions of this module that have no numba cache index in `cache` yet."""
    kernels = [
        f.py_func.__name__
        for f in globals().values()
        if isinstance(f, numba.core.dispatcher.Dispatcher) and f.py_func.__module__ == __name__
    ]
    return [name for name in kernels if not any(cache.glob(f"control.{name}-*.nbi"))]


def announce_compilation() -> None:
    """Log once per process when a kernel above is not cached yet: the first env steps of a fresh
    checkout compile them (numba: about 30 s on two cores; cached in src/alter/envs/__pycache__, so later
    processes start at once), which would otherwise look like a hang."""
    global _ANNOUNCED
    if not _ANNOUNCED and uncompiled_kernels():
        LOG.info("compiling the arm controller's kernels (numba, once per checkout, about 30 s)")
    _ANNOUNCED = True


class ArmTorques:
    """Per-substep torques of one single-arm robot under robosuite's OSC (fixed impedance, no
    interpolator, input frame "base") plus its gripper command."""

    def __init__(self, sim, robot):
        announce_compilation()
        self.sim = sim
        self.robot = robot
        cc = robot.composite_controller
        (self.arm,) = robot.arms
        self.osc = cc.part_controllers[self.arm]
        if not isinstance(self.osc, OperationalSpaceController) or self.osc.input_ref_frame != "base":
            raise ValueError("ArmTorques mirrors robosuite's OSC with input_ref_frame='base' only")
        if self.osc.interpolator_pos is not None or self.osc.interpolator_ori is not None:
            raise ValueError("ArmTorques does not implement OSC interpolators")
        self.gripper_name = robot.get_gripper_name(self.arm)
        model = sim.model
        self.ref_site = model.site_name2id(self.osc.ref_name)
        self.center_site = model.site_name2id(f"{self.osc.naming_prefix}{self.osc.part_name}_center")
        self.qpos_index = np.asarray(self.osc.qpos_index, dtype=np.int64)
        self.qvel_index = np.asarray(self.osc.qvel_index, dtype=np.int64)
        self.arm_act = np.asarray(robot._ref_actuators_indexes_dict[self.arm])
        self.arm_low = model.actuator_ctrlrange[self.arm_act, 0].copy()
        self.arm_high = model.actuator_ctrlrange[self.arm_act, 1].copy()
        self.grip_act = np.asarray(robot._ref_actuators_indexes_dict[self.gripper_name])
        self.arm_act_i = self.arm_act.astype(np.int64)
        self.grip_act_i = self.grip_act.astype(np.int64)
        grip_range = model.actuator_ctrlrange[self.grip_act]
        self.grip_low, self.grip_high = grip_range[:, 0].copy(), grip_range[:, 1].copy()
        nv = model.nv
        self._jacp = np.zeros((3, nv))
        self._jacr = np.zeros((3, nv))
        self._cjacp = np.zeros((3, nv))
        self._cjacr = np.zeros((3, nv))
        self.grip_ctrl = None
        self._kp = np.asarray(self.osc.kp, dtype=np.float64)
        self._kd = np.asarray(self.osc.kd, dtype=np.float64)
        self._initial_joint = np.asarray(self.osc.initial_joint, dtype=np.float64)
        self._uncoupling = bool(self.osc.uncoupling)
        self.gripper = robot.gripper[self.arm]
        self.grip_controller = cc.part_controllers[self.gripper_name]
        self.arm_slice = slice(*cc._action_split_indexes[self.arm])
        self.grip_slice = slice(*cc._action_split_indexes[self.gripper_name])
        osc, gc = self.osc, self.grip_controller
        # the configurations policy_substep mirrors; any other runs robosuite's code
        self.fast_goal = (
            type(cc) is CompositeController
            and osc.impedance_mode == "fixed"
            and osc.input_type == "delta"
            and osc.use_ori
            and osc.position_limits is None
            and not np.array(osc.orientation_limits).any()
            and type(gc) is SimpleGripController
            and gc.interpolator is None
            and gc.use_action_scaling
        )
        if self.fast_goal:
            self._osc_scaling = _scaling(osc)
            self._grip_scaling = _scaling(gc)
            g_min = np.asarray(gc.actuator_min, dtype=np.float64)
            g_max = np.asarray(gc.actuator_max, dtype=np.float64)
            self._grip_bias = 0.5 * (g_max + g_min)
            self._grip_weight = 0.5 * (g_max - g_min)

    def policy_substep(self, action, mass_matrix_full, ctrl) -> None:
        """First substep of a control step: robosuite's set_goal + run_controller for this arm and
        its gripper (FixedBaseRobot.control(policy_step=True)) in one compiled call (policy_torques).
        Leaves the goal in the OSC and gripper controllers as robosuite would."""
        if not self.goal_is_fast():
            self.policy_substep_reference(action, mass_matrix_full, ctrl)
            return
        action = np.asarray(action, dtype=np.float64)
        grip_cmd = self.grip_command(action)
        grip_ctrl = np.empty(self.grip_act.shape)
        data = self.sim.data._data
        model = self.sim.model._model
        mujoco.mj_jacSite(model, data, self._jacp, self._jacr, self.ref_site)
        mujoco.mj_jacSite(model, data, self._cjacp, self._cjacr, self.center_site)
        in_min, in_max, scale, in_mid, out_mid = self._osc_scaling
        g_min, g_max, g_scale, g_in_mid, g_out_mid = self._grip_scaling
        goal_pos, goal_ori = policy_torques(
            self._jacp, self._jacr, self._cjacp, self._cjacr, data.qvel, data.qpos, self.qvel_index,
            self.qpos_index, mass_matrix_full, data.site_xpos, data.site_xmat, self.center_site, self.ref_site,
            np.ascontiguousarray(action[self.arm_slice]), in_min, in_max, scale, in_mid, out_mid, self._kp,
            self._kd, self._initial_joint, data.qfrc_bias, self._uncoupling, self.arm_low, self.arm_high,
            ctrl, self.arm_act_i, grip_cmd, g_min, g_max, g_scale, g_in_mid, g_out_mid, self._grip_bias,
            self._grip_weight, self.grip_low, self.grip_high, self.grip_act_i, grip_ctrl,
        )  # fmt: skip
        self.leave_goal(goal_pos, goal_ori, grip_ctrl, grip_cmd)

    def goal_is_fast(self) -> bool:
        """Whether this control step's first substep takes the compiled goal (policy_substep's fast
        path). robosuite reuses the kinematics it cached at construction on the first control step
        after a reset (its update flag is clear until run_controller sets it): its code runs there."""
        osc = self.osc
        return self.fast_goal and osc.new_update and osc._goal_update_mode == "achieved"

    def grip_command(self, action: np.ndarray) -> np.ndarray:
        """The gripper model's command for a control step's `action`, per gripper actuator (the model
        keeps state: one call per control step)."""
        grip_cmd = np.asarray(self.gripper.format_action(action[self.grip_slice]), dtype=np.float64)
        return np.broadcast_to(grip_cmd, self.grip_act.shape)

    def leave_goal(self, goal_pos, goal_ori, grip_ctrl, grip_cmd) -> None:
        """Keep the compiled first substep's goal and gripper control for the later substeps, and
        leave in robosuite's controllers what its set_goal would (apply_reference and the reference
        path read them)."""
        self._goal_pos, self._goal_ori = goal_pos, goal_ori
        self._grip_ctrl = self.grip_ctrl = grip_ctrl
        self.osc.goal_pos, self.osc.goal_ori = goal_pos, goal_ori
        g_min, g_max, g_scale, g_in_mid, g_out_mid = self._grip_scaling
        self.grip_controller.goal_qvel = (np.clip(grip_cmd, g_min, g_max) - g_in_mid) * g_scale + g_out_mid

    def policy_substep_reference(self, action, mass_matrix_full, ctrl) -> None:
        """First substep of a control step: exactly robosuite's FixedBaseRobot.control(policy_step=True)
        (minus its proprio buffers), which sets the goal and may use state cached before this substep.
        `mass_matrix_full` is unused (robosuite forms its own)."""
        cc = self.robot.composite_controller
        cc.update_state()
        cc.set_goal(action)
        applied = cc.run_controller(self.robot._enabled_parts)
        ctrl[self.arm_act] = np.clip(applied[self.arm], self.arm_low, self.arm_high)
        osc = self.osc
        self._kp = np.asarray(osc.kp, dtype=np.float64)
        self._kd = np.asarray(osc.kd, dtype=np.float64)
        self._initial_joint = np.asarray(osc.initial_joint, dtype=np.float64)
        # the gripper command depends on the goal only: reuse it for the other substeps
        self.grip_ctrl = np.clip(applied[self.gripper_name], self.grip_low, self.grip_high)
        ctrl[self.grip_act] = self.grip_ctrl
        # the goal is fixed for the rest of the control step (no interpolator)
        self._goal_pos = np.asarray(osc.goal_pos, dtype=np.float64)
        self._goal_ori = np.ascontiguousarray(osc.goal_ori, dtype=np.float64)
        self._uncoupling = bool(osc.uncoupling)
        self._grip_ctrl = np.broadcast_to(
            np.asarray(self.grip_ctrl, dtype=np.float64), self.grip_act.shape
        ).copy()

    def apply(self, mass_matrix_full, ctrl) -> None:
        """Any later substep: robosuite's OSC law on the fresh state, written into `ctrl` with the
        gripper command, in one compiled call (clipped_osc_torques)."""
        data = self.sim.data._data
        model = self.sim.model._model
        mujoco.mj_jacSite(model, data, self._jacp, self._jacr, self.ref_site)
        mujoco.mj_jacSite(model, data, self._cjacp, self._cjacr, self.center_site)
        clipped_osc_torques(
            self._jacp, self._jacr, self._cjacp, self._cjacr, data.qvel, data.qpos, self.qvel_index,
            self.qpos_index, mass_matrix_full, data.site_xpos, data.site_xmat, self.center_site,
            self.ref_site, self._goal_pos, self._goal_ori, self._kp, self._kd, self._initial_joint,
            data.qfrc_bias, self._uncoupling, self.arm_low, self.arm_high, ctrl, self.arm_act_i,
            self.grip_act_i, self._grip_ctrl,
        )  # fmt: skip

    def apply_reference(self, mass_matrix_full, ctrl) -> None:
        """`apply` step by step in Python around osc_law with robosuite's own opspace kernels (the
        previous hot path; tests compare them)."""
        data = self.sim.data._data
        model = self.sim.model._model
        osc = self.osc
        mujoco.mj_jacSite(model, data, self._jacp, self._jacr, self.ref_site)
        mujoco.mj_jacSite(model, data, self._cjacp, self._cjacr, self.center_site)
        torques = osc_law(
            self._jacp,
            self._jacr,
            self._cjacp,
            self._cjacr,
            data.qvel,
            data.qpos,
            self.qvel_index,
            self.qpos_index,
            mass_matrix_full,
            data.site_xpos[self.center_site],
            data.site_xmat[self.center_site].reshape(3, 3),
            data.site_xpos[self.ref_site],
            data.site_xmat[self.ref_site].reshape(3, 3),
            np.asarray(osc.goal_pos, dtype=np.float64),
            np.asarray(osc.goal_ori, dtype=np.float64),
            self._kp,
            self._kd,
            self._initial_joint,
            data.qfrc_bias[self.qvel_index],
            bool(osc.uncoupling),
            True,
        )
        ctrl[self.arm_act] = np.clip(torques, self.arm_low, self.arm_high)
        ctrl[self.grip_act] = self.grip_ctrl


class ArmGroup:
    """The arms of one env stacked for the compiled substeps (control_step, later_substeps). Each
    arm's Jacobian buffers become views of one array, so either path leaves the same numbers in them.
    `of` returns None when the arms cannot be stacked (different joint or gripper actuator counts) or
    the MuJoCo library file is not found: the env then keeps its Python substep loop."""

    def __init__(self, arms: list[ArmTorques]):
        self.arms = arms
        nv = arms[0]._jacp.shape[1]
        self.jacobians = np.zeros((len(arms), 4, 3, nv))
        for arm, jac in zip(arms, self.jacobians, strict=True):
            arm._jacp, arm._jacr, arm._cjacp, arm._cjacr = jac

        def stack(name, dtype):
            return np.ascontiguousarray(
                np.stack([np.asarray(getattr(arm, name)) for arm in arms]), dtype=dtype
            )

        self.sites = np.array([[arm.center_site, arm.ref_site] for arm in arms], dtype=np.int64)
        self.qvel_index, self.qpos_index = stack("qvel_index", np.int64), stack("qpos_index", np.int64)
        self.low, self.high = stack("arm_low", np.float64), stack("arm_high", np.float64)
        self.arm_act, self.grip_act = stack("arm_act_i", np.int64), stack("grip_act_i", np.int64)
        n_arms, n_joints = self.qvel_index.shape
        self.goal_pos, self.goal_ori = np.zeros((n_arms, 3)), np.zeros((n_arms, 3, 3))
        self.kp, self.kd = np.zeros((n_arms, 6)), np.zeros((n_arms, 6))
        self.initial_joint = np.zeros((n_arms, n_joints))
        self.uncoupling = np.zeros(n_arms, dtype=np.bool_)
        self.grip_ctrl = np.zeros(self.grip_act.shape)
        # the first substep's goal in the same call (control_step), when every arm takes the fast goal
        self.fast_goal = all(arm.fast_goal for arm in arms)
        if self.fast_goal:
            self.osc_scaling = np.array([arm._osc_scaling for arm in arms], dtype=np.float64)
            self.grip_scaling = np.array([arm._grip_scaling for arm in arms], dtype=np.float64)
            self.grip_bias, self.grip_weight = (
                stack("_grip_bias", np.float64),
                stack("_grip_weight", np.float64),
            )
            self.grip_low, self.grip_high = stack("grip_low", np.float64), stack("grip_high", np.float64)
            self.arm_action = np.zeros((n_arms, self.osc_scaling.shape[2]))
            self.grip_cmd = np.zeros(self.grip_act.shape)

    @classmethod
    def of(cls, arms: list[ArmTorques]) -> "ArmGroup | None":
        if not arms or MUJOCO_FUNCTIONS is None:
            return None
        shapes = {
            (arm.qvel_index.shape, arm.qpos_index.shape, arm.grip_act.shape, arm._jacp.shape) for arm in arms
        }
        return cls(arms) if len(shapes) == 1 else None

    def control_step(self, sim, actions, n_substeps: int, mass_matrix_full: np.ndarray) -> bool:
        """A whole control step in one compiled call (control_substeps), with the first substep's goal
        and gripper command as ArmTorques.policy_substep forms them and leaves them behind. False (and
        nothing done) when an arm is not on policy_substep's fast path this step (robosuite's code
        runs there: TaskEnv.step then takes the first substep in Python and later_substeps)."""
        if not self.fast_goal or not all(arm.goal_is_fast() for arm in self.arms):
            return False
        for a, (arm, action) in enumerate(zip(self.arms, actions, strict=True)):
            action = np.asarray(action, dtype=np.float64)
            self.arm_action[a] = action[arm.arm_slice]
            self.grip_cmd[a] = arm.grip_command(action)
        self._run(
            control_substeps, sim, n_substeps, mass_matrix_full, self.arm_action, self.osc_scaling,
            self.grip_cmd, self.grip_scaling, self.grip_bias, self.grip_weight, self.grip_low, self.grip_high,
        )  # fmt: skip
        for a, arm in enumerate(self.arms):  # what policy_substep leaves behind
            arm.leave_goal(
                self.goal_pos[a].copy(), self.goal_ori[a].copy(), self.grip_ctrl[a].copy(), self.grip_cmd[a]
            )
        return True

    def later_substeps(self, sim, n_substeps: int, mass_matrix_full: np.ndarray) -> None:
        """The control step's substeps after the first (which set every arm's goal, gains and gripper
        command): TaskEnv.step's per-substep loop in one compiled call."""
        for a, arm in enumerate(self.arms):
            self.goal_pos[a], self.goal_ori[a] = arm._goal_pos, arm._goal_ori
            self.grip_ctrl[a] = arm._grip_ctrl
        self._run(later_substeps, sim, n_substeps, mass_matrix_full)

    def _run(self, kernel, sim, n_substeps: int, mass_matrix_full: np.ndarray, *first_substep) -> None:
        """kernel(the MuJoCo functions and pointers, n_substeps, the state arrays, the stacked arm
        arrays, *first_substep) with the arms' current gains."""
        for a, arm in enumerate(self.arms):
            self.kp[a], self.kd[a], self.initial_joint[a] = arm._kp, arm._kd, arm._initial_joint
            self.uncoupling[a] = arm._uncoupling
        model, data = sim.model._model, sim.data._data
        kernel(
            MUJOCO_FUNCTIONS, np.uint64(model._address), np.uint64(data._address), n_substeps, mass_matrix_full,
            data.qM, data.qvel, data.qpos, data.qfrc_bias, data.site_xpos, data.site_xmat, data.ctrl,
            self.jacobians, self.sites, self.qvel_index, self.qpos_index, self.goal_pos, self.goal_ori, self.kp,
            self.kd, self.initial_joint, self.uncoupling, self.low, self.high, self.arm_act, self.grip_act,
            self.grip_ctrl, *first_substep,
        )  # fmt: skip


def full_mass_matrix(sim, out: np.ndarray) -> np.ndarray:
    """The dense nv x nv mass matrix of the current substep (shared by all arms)."""
    mujoco.mj_fullM(sim.model._model, out, sim.data._data.qM)
    return out
