"""Per-agent observations: what one robot's own sensors report, in that robot's own base frame.

`state` is a fixed layout shared by all three tasks (STATE_FIELDS): what the agent's shoulder camera
could see. An object or scene element that the task does not have is encoded as all zeros, including
its `present` flag, wherever it is absent. Nothing here reads the other robot's joints or sensors.
Besides poses, `state` holds offsets between what the camera sees: the agent's own finger pads to
the grasp points (the handle bar's centre, the sponge's upper half), also clipped to +-OFFSET_CLIP so
the last centimetres of a reach keep their resolution after z-scoring, and the tray / sponge to their
pads. A policy reads the closed-loop error directly from them instead of as a difference of two
z-scored inputs (a grasp needs ~1 cm where positions span ~30 cm).
`proprio` is the agent's own end-effector pose and finger gap.
"""

import math

import numpy as np

from alter.envs import scene

STATE_FIELDS = (
    ("tray_present", 1),
    ("tray_pos", 3),  # centre of the tray's base box
    ("tray_quat", 4),  # w, x, y, z with w >= 0
    ("sponge_present", 1),
    ("sponge_pos", 3),
    ("sponge_quat", 4),
    ("dest_pad0_present", 1),
    ("dest_pad0_target", 1),  # 1 on the pad the tray is to be taken to now (it is drawn green)
    ("dest_pad0_pos", 3),
    ("dest_pad1_present", 1),
    ("dest_pad1_target", 1),
    ("dest_pad1_pos", 3),
    ("return_pad_present", 1),
    ("return_pad_target", 1),  # 1 while the tray is to be taken to the return pad (no pad is green)
    ("return_pad_pos", 3),
    ("sponge_pad_present", 1),
    ("sponge_pad_pos", 3),
    ("dirt_present", 1),
    ("dirt_pos", 3),  # dirt patch centre
    ("dirt_mask", scene.N_TILES),  # 1 = still dirty, x-major tile order (scene.TILE_CENTRES)
    ("bar_from_pads", 3),  # handle bar centre minus this agent's finger-pad midpoint
    ("bar_from_pads_near", 3),  # the same, clipped to +-OFFSET_CLIP
    ("sponge_from_pads", 3),  # sponge grasp point (upper half) minus the finger-pad midpoint
    ("sponge_from_pads_near", 3),
    ("tray_from_dest_pad0", 3),  # tray base centre minus the pad centre
    ("tray_from_dest_pad1", 3),
    ("tray_from_return_pad", 3),
    ("sponge_from_sponge_pad", 3),
)
OFFSET_CLIP = 0.04  # m
# The fields each object group fills (`agent_state`); a scene without the group leaves them all zero.
TRAY_FIELDS = (
    "tray_present", "tray_pos", "tray_quat",
    "dest_pad0_present", "dest_pad0_target", "dest_pad0_pos",
    "dest_pad1_present", "dest_pad1_target", "dest_pad1_pos",
    "return_pad_present", "return_pad_target", "return_pad_pos",
    "bar_from_pads", "bar_from_pads_near",
    "tray_from_dest_pad0", "tray_from_dest_pad1", "tray_from_return_pad",
)  # fmt: skip
SPONGE_FIELDS = (
    "sponge_present", "sponge_pos", "sponge_quat",
    "sponge_pad_present", "sponge_pad_pos",
    "dirt_present", "dirt_pos", "dirt_mask",
    "sponge_from_pads", "sponge_from_pads_near", "sponge_from_sponge_pad",
)  # fmt: skip
# The object groups of the `objects` state tokeniser (alter.models.encoders.GroupedStateTokenizer): each
# source task's objects, so every STATE_FIELDS entry is in exactly one.
OBJECT_GROUPS = (TRAY_FIELDS, SPONGE_FIELDS)
# In the two-arm task, the objects of each agent's partner: robot 0 carries the tray, robot 1 the sponge.
PARTNER_FIELDS = {0: SPONGE_FIELDS, 1: TRAY_FIELDS}
PROPRIO_FIELDS = (
    ("eef_pos", 3),  # grip site
    ("eef_quat", 4),  # w, x, y, z with w >= 0
    ("finger_gap", 1),  # distance between the two finger pads (m)
)


def _slices(fields):
    out, start = {}, 0
    for name, size in fields:
        out[name] = slice(start, start + size)
        start += size
    return out, start


STATE_SLICES, STATE_DIM = _slices(STATE_FIELDS)
PROPRIO_SLICES, PROPRIO_DIM = _slices(PROPRIO_FIELDS)


def object_groups() -> tuple[tuple[int, ...], ...]:
    """The indices into `state` of each of OBJECT_GROUPS (ModelConfig.state_groups)."""
    return tuple(
        tuple(i for name in group for i in range(STATE_SLICES[name].start, STATE_SLICES[name].stop))
        for group in OBJECT_GROUPS
    )


def mat_to_quat(mat) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's branches; the scalar
    arithmetic in Python floats, the same IEEE operations as on numpy scalars, faster)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(mat, dtype=float).tolist()
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array((0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s))
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = np.array(((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s))
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = np.array(((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s))
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = np.array(((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s))
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_to_mat(q) -> np.ndarray:
    w, x, y, z = (np.asarray(q, dtype=float) / np.linalg.norm(q)).tolist()
    return np.array(
        (
            (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
        )
    )


class BaseFrame:
    """A robot's base frame: world -> base transforms of points and orientations."""

    def __init__(self, pos, rot):
        self.pos = np.asarray(pos, dtype=float)
        self.rot = np.asarray(rot, dtype=float)

    def point(self, p) -> np.ndarray:
        return self.rot.T @ (np.asarray(p, dtype=float) - self.pos)

    def mat(self, m) -> np.ndarray:
        return self.rot.T @ np.asarray(m, dtype=float)

    def quat(self, q_wxyz) -> np.ndarray:
        return mat_to_quat(self.mat(quat_to_mat(q_wxyz)))


def agent_frame(env, agent: int) -> BaseFrame:
    return BaseFrame(env.base_pos[agent], env.base_rot[agent])


def agent_state(env, agent: int) -> np.ndarray:
    """The `state` vector of one agent (float32, STATE_DIM), from object poses only. The entries that
    stay fixed for the scene's mode (presence flags, pad and dirt positions) come from a per-env cache
    (_fixed_state); the rest is computed with agent_state_reference's arithmetic."""
    frame = agent_frame(env, agent)
    out = _fixed_state(env, agent, frame).copy()
    rot_t = frame.rot.T
    pads = env.pad_midpoint(agent)

    def put_offset(name, world_vector):
        vector = rot_t @ world_vector  # a direction: rotate only
        out[STATE_SLICES[name]] = vector
        if name + "_near" in STATE_SLICES:
            out[STATE_SLICES[name + "_near"]] = np.minimum(np.maximum(vector, -OFFSET_CLIP), OFFSET_CLIP)

    if env.HAS_TRAY:
        tray = env.tray_pos()
        put_offset("bar_from_pads", scene.bar_point(tray) - pads)
        for i, pad in enumerate(_TRAY_PADS_WORLD):
            put_offset(f"tray_from_dest_pad{i}", tray - pad)
        put_offset("tray_from_return_pad", tray - _RETURN_PAD_WORLD)
        out[STATE_SLICES["tray_pos"]] = frame.point(tray)
        out[STATE_SLICES["tray_quat"]] = frame.quat(env.tray_quat())
        for i in range(len(scene.DEST_PAD_OFFSETS)):
            out[STATE_SLICES[f"dest_pad{i}_target"]] = float(i == env.target_pad and not env.tray_returns)
        out[STATE_SLICES["return_pad_target"]] = float(env.tray_returns)
    if env.HAS_SPONGE:
        sponge = env.sponge_pos()
        put_offset("sponge_from_pads", scene.sponge_grasp_point(sponge) - pads)
        put_offset("sponge_from_sponge_pad", sponge - _SPONGE_PADS_WORLD[env.sponge_side])
        out[STATE_SLICES["sponge_pos"]] = frame.point(sponge)
        out[STATE_SLICES["sponge_quat"]] = frame.quat(env.sponge_quat())
        out[STATE_SLICES["dirt_mask"]] = ~env.wiped
    return out.astype(np.float32)


# the world points agent_state measures the tray and the sponge from (as agent_state_reference forms them)
_TRAY_PADS_WORLD = tuple(scene.table_point(offset, scene.TRAY_REST_Z) for offset in scene.DEST_PAD_OFFSETS)
_RETURN_PAD_WORLD = scene.table_point(scene.RETURN_PAD_OFFSET, scene.TRAY_REST_Z)
_SPONGE_PADS_WORLD = tuple(
    scene.table_point(offset, scene.SPONGE_REST_Z) for offset in scene.SPONGE_PAD_OFFSETS
)


def _fixed_state(env, agent: int, frame: BaseFrame) -> np.ndarray:
    """The entries of an agent's `state` that depend only on its base frame (fixed when the env is
    built) and the sponge's side (float64, zeros elsewhere), cached in env._fixed_states per (agent,
    side)."""
    side = env.sponge_side if env.HAS_SPONGE else None
    cache = env._fixed_states
    key = (agent, side)
    if key not in cache:
        out = np.zeros(STATE_DIM, dtype=np.float64)

        def put(name, value):
            out[STATE_SLICES[name]] = value

        if env.HAS_TRAY:
            put("tray_present", 1.0)
            for i, offset in enumerate(scene.DEST_PAD_OFFSETS):
                put(f"dest_pad{i}_present", 1.0)
                put(f"dest_pad{i}_pos", frame.point(scene.table_point(offset)))
            put("return_pad_present", 1.0)
            put("return_pad_pos", frame.point(scene.table_point(scene.RETURN_PAD_OFFSET)))
        if env.HAS_SPONGE:
            put("sponge_present", 1.0)
            put("sponge_pad_present", 1.0)
            put("sponge_pad_pos", frame.point(scene.table_point(scene.SPONGE_PAD_OFFSETS[side])))
            put("dirt_present", 1.0)
            put("dirt_pos", frame.point(scene.TABLE_TOP))
        cache[key] = out
    return cache[key]


def agent_state_reference(env, agent: int) -> np.ndarray:
    """`agent_state` computed field by field, every constant included (the tests compare the two)."""
    frame = agent_frame(env, agent)
    out = np.zeros(STATE_DIM, dtype=np.float64)

    def put(name, value):
        out[STATE_SLICES[name]] = value

    pads = env.pad_midpoint(agent)

    def put_offset(name, world_vector):
        vector = frame.rot.T @ np.asarray(world_vector, dtype=float)  # a direction: rotate only
        put(name, vector)
        if name + "_near" in STATE_SLICES:
            put(name + "_near", np.clip(vector, -OFFSET_CLIP, OFFSET_CLIP))

    if env.HAS_TRAY:
        tray = env.tray_pos()
        put_offset("bar_from_pads", scene.bar_point(tray) - pads)
        for i, pad_offset in enumerate(scene.DEST_PAD_OFFSETS):
            put_offset(f"tray_from_dest_pad{i}", tray - scene.table_point(pad_offset, scene.TRAY_REST_Z))
        put_offset(
            "tray_from_return_pad", tray - scene.table_point(scene.RETURN_PAD_OFFSET, scene.TRAY_REST_Z)
        )
        put("tray_present", 1.0)
        put("tray_pos", frame.point(env.tray_pos()))
        put("tray_quat", frame.quat(env.tray_quat()))
        for i, offset in enumerate(scene.DEST_PAD_OFFSETS):
            put(f"dest_pad{i}_present", 1.0)
            put(f"dest_pad{i}_target", float(i == env.target_pad and not env.tray_returns))
            put(f"dest_pad{i}_pos", frame.point(scene.table_point(offset)))
        put("return_pad_present", 1.0)
        put("return_pad_target", float(env.tray_returns))
        put("return_pad_pos", frame.point(scene.table_point(scene.RETURN_PAD_OFFSET)))
    if env.HAS_SPONGE:
        sponge = env.sponge_pos()
        put_offset("sponge_from_pads", scene.sponge_grasp_point(sponge) - pads)
        pad = scene.table_point(scene.SPONGE_PAD_OFFSETS[env.sponge_side], scene.SPONGE_REST_Z)
        put_offset("sponge_from_sponge_pad", sponge - pad)
        put("sponge_present", 1.0)
        put("sponge_pos", frame.point(env.sponge_pos()))
        put("sponge_quat", frame.quat(env.sponge_quat()))
        put("sponge_pad_present", 1.0)
        put("sponge_pad_pos", frame.point(scene.table_point(scene.SPONGE_PAD_OFFSETS[env.sponge_side])))
        put("dirt_present", 1.0)
        put("dirt_pos", frame.point(scene.TABLE_TOP))
        put("dirt_mask", (~env.wiped).astype(np.float64))
    return out.astype(np.float32)


def agent_proprio(env, agent: int) -> np.ndarray:
    """The `proprio` vector of one agent (float32, PROPRIO_DIM)."""
    frame = agent_frame(env, agent)
    return np.concatenate(
        [frame.point(env.eef_pos(agent)), mat_to_quat(frame.mat(env.eef_mat(agent))), [env.finger_gap(agent)]]
    ).astype(np.float32)


def hide_partner_objects(state, agent: int) -> np.ndarray:
    """A two-arm agent's `state` as its source scene shows it: its partner's objects absent (all zeros).

    Robot 0 (the tray) then reads as in place-return, robot 1 (the sponge) as in wipe-return. A
    diagnostic only (`alter evaluate --hide-partner-objects`): the paper's robots see everything their
    camera sees, so no method is trained or evaluated on hidden objects.
    """
    if agent not in PARTNER_FIELDS:
        raise ValueError(f"agent {agent}: the two-arm task has agents {sorted(PARTNER_FIELDS)}")
    out = np.array(state, dtype=np.float32, copy=True)
    for name in PARTNER_FIELDS[agent]:
        out[..., STATE_SLICES[name]] = 0.0
    return out
