"""Every geometric constant and success threshold of the three simulated tasks, in one place.

World frame: origin on the floor under the table centre, z up. Robot 0 sits on the -Y side facing +Y,
robot 1 on the +Y side facing -Y (docs/simulation.md, "Scene, as built"). Offsets named `*_OFFSET` are relative to the
table-top centre (TABLE_TOP). The predicates at the bottom are pure functions of object positions so
that tests can check them on constructed states.
"""

import numpy as np

from alter.study import COLLAB_TASK, PAPER_EPISODE_CAP, PLACE_RETURN, ROBOTS, WIPE_RETURN

# --- table -------------------------------------------------------------------------------------------
TABLE_FULL_SIZE = (0.95, 1.4, 0.05)  # x, y, z (m)
TABLE_TOP_Z = 0.8
TABLE_FRICTION = (1.0, 5e-3, 1e-4)
TABLE_TOP = np.array((0.0, 0.0, TABLE_TOP_Z))

# --- robots ------------------------------------------------------------------------------------------
# robosuite places a table robot 0.16 m behind the table edge (measured along the table's x length,
# which TwoArmLift also uses for the opposed setting); the authors pulled the bases 0.2 m further back.
ROBOSUITE_TABLE_OFFSET = 0.16
BASE_PULLBACK = 0.2
BASE_DISTANCE = ROBOSUITE_TABLE_OFFSET + TABLE_FULL_SIZE[0] / 2 + BASE_PULLBACK  # |y| of each base: 0.835 m
BASE_Z = 0.912  # height of the arm's base frame (robosuite's default with its pedestal; kept without it)
# Slot s: base position and yaw. Slot 0 faces +Y, slot 1 faces -Y.
BASE_POS = (np.array((0.0, -BASE_DISTANCE, BASE_Z)), np.array((0.0, BASE_DISTANCE, BASE_Z)))
BASE_YAW = (np.pi / 2, -np.pi / 2)
PEDESTAL_RADIUS = 0.09  # plain visual cylinder standing in for robosuite's pedestal meshes
# Gripper per robot. robosuite's Kinova3 default, the Robotiq 85, stops half closed (its inner
# fingers collide with their knuckles; the pads stay 6 cm apart), so it cannot pinch the 12 mm bar.
GRIPPERS = dict(zip(ROBOTS, ("PandaGripper", "default"), strict=True))  # Kinova3, XArm7

# --- handled tray ("handle cube") -----------------------------------------------------------------
TRAY_BASE_HALF = (0.05, 0.05, 0.02)
TRAY_POST_HEIGHT = 0.10  # from the base's top face to the top of the bar
TRAY_POST_SPACING = 0.10  # outer span of the two posts (they stand flush with the base edges)
TRAY_BAR_THICKNESS = 0.012
TRAY_DENSITY = 500.0
TRAY_SPAWN_JITTER = 0.02  # uniform +- in x and y
# The posts stand at +-y so the bar runs along world y: robot 0's fingers, which close along world x in
# its default top-down grasp, pinch the bar across its thickness without turning the wrist.
TRAY_REST_Z = TABLE_TOP_Z + TRAY_BASE_HALF[2]  # base-centre height when resting on the table
TRAY_BAR_Z = TABLE_TOP_Z + 2 * TRAY_BASE_HALF[2] + TRAY_POST_HEIGHT - TRAY_BAR_THICKNESS / 2

# --- dirt patch ------------------------------------------------------------------------------------
DIRT_HALF = (0.05, 0.08)  # x, y
DIRT_GRID = (5, 8)  # tiles along x, along y: 40 tiles of 2 x 2 cm
N_TILES = DIRT_GRID[0] * DIRT_GRID[1]
DIRT_TILE_THICKNESS = 0.001  # visual only
WIPE_MAX_HEIGHT = 0.04  # sponge centre must be below table_z + this
WIPE_MARGIN = 0.005  # tile centre within sponge half-size + this (in x and in y)

# --- sponge -----------------------------------------------------------------------------------------
SPONGE_HALF = (0.03, 0.05, 0.03)
SPONGE_DENSITY = 100.0
SPONGE_SPAWN_OFFSETS = ((-0.20, 0.20), (0.20, 0.20))  # indexed by sponge side
SPONGE_SPAWN_JITTER = 0.03
SPONGE_REST_Z = TABLE_TOP_Z + SPONGE_HALF[2]
# The sponge's return pad is its nominal spawn mirrored across x = 0.
SPONGE_PAD_OFFSETS = tuple((-x, y) for x, y in SPONGE_SPAWN_OFFSETS)
SPONGE_PAD_HALF = (0.08, 0.06)

# --- tray pads --------------------------------------------------------------------------------------
DEST_PAD_OFFSETS = ((-0.20, -0.25), (0.20, -0.25))  # "waiting" pads on robot 0's side
DEST_PAD_HALF = (0.06, 0.06)
RETURN_PAD_OFFSET = (0.0, 0.0)  # marker under the dirt patch centre
RETURN_PAD_HALF = (0.015, 0.015)
PAD_THICKNESS = 0.0005

# --- success thresholds ------------------------------------------------------------------------------
COVERAGE_SUCCESS = 0.6  # 24 of 40 tiles
TWO_ARM_TRAY_TOL = RETURN_PAD_HALF  # 1.5 cm in x and in y
TWO_ARM_SPONGE_TOL = SPONGE_PAD_HALF  # 8 cm in x, 6 cm in y
# Our reading of "ends on the pad": the object also rests on the table (not held in the air above it).
REST_HEIGHT_TOL = 0.005

# --- control and episodes -------------------------------------------------------------------------
CONTROL_FREQ = 20  # Hz; robosuite's physics timestep is 2 ms, so 25 substeps per env step
EPISODE_CAP = PAPER_EPISODE_CAP  # the paper's hard cutoff (env steps)

# --- cameras ---------------------------------------------------------------------------------------
SHOULDER_OFFSET = (0.3, 0.0, 1.0)  # in the robot's base frame
SHOULDER_TARGET = TABLE_TOP + np.array((0.0, 0.0, 0.025))
SHOULDER_FOVY = 60.0
IMAGE_SIZE = 84

# --- modes -----------------------------------------------------------------------------------------
TWO_ARM_MODES = ("pad0_side0", "pad0_side1", "pad1_side0", "pad1_side1")
PLACE_MODES = ("forward_pad0", "forward_pad1", "backward_pad0", "backward_pad1")
WIPE_MODES = ("side0", "side1")
# each task's modes (the env classes' MODES, tests/test_envs.py), readable without robosuite
TASK_MODES = {COLLAB_TASK: TWO_ARM_MODES, PLACE_RETURN: PLACE_MODES, WIPE_RETURN: WIPE_MODES}


def table_point(offset_xy, z=TABLE_TOP_Z) -> np.ndarray:
    """World position of a table-centre offset (x, y) at height z."""
    return np.array((TABLE_TOP[0] + offset_xy[0], TABLE_TOP[1] + offset_xy[1], z))


def tile_centres() -> np.ndarray:
    """(40, 2) world x, y of the dirt tile centres, x-major (index = ix * 8 + iy)."""
    nx, ny = DIRT_GRID
    xs = TABLE_TOP[0] + (np.arange(nx) + 0.5) * (2 * DIRT_HALF[0] / nx) - DIRT_HALF[0]
    ys = TABLE_TOP[1] + (np.arange(ny) + 0.5) * (2 * DIRT_HALF[1] / ny) - DIRT_HALF[1]
    return np.array([(x, y) for x in xs for y in ys])


TILE_CENTRES = tile_centres()
TILE_HALF = (DIRT_HALF[0] / DIRT_GRID[0], DIRT_HALF[1] / DIRT_GRID[1])


# --- predicates --------------------------------------------------------------------------------------
def tiles_under_sponge(sponge_pos) -> np.ndarray:
    """Boolean (40,) mask of tiles the sponge wipes at this instant (the task facts: centre below
    table_z + 4 cm and within sponge half-size + 5 mm of the tile centre in x and in y)."""
    sponge_pos = np.asarray(sponge_pos, dtype=float)
    if sponge_pos[2] >= TABLE_TOP_Z + WIPE_MAX_HEIGHT:
        return np.zeros(N_TILES, dtype=bool)
    d = np.abs(TILE_CENTRES - sponge_pos[:2])
    return (d[:, 0] < SPONGE_HALF[0] + WIPE_MARGIN) & (d[:, 1] < SPONGE_HALF[1] + WIPE_MARGIN)


def coverage(wiped) -> float:
    """Fraction of wiped tiles."""
    return float(np.count_nonzero(wiped)) / N_TILES


def within(pos, target_xy, half) -> bool:
    """|pos - target| < half in x and in y."""
    return bool(abs(pos[0] - target_xy[0]) < half[0] and abs(pos[1] - target_xy[1]) < half[1])


def resting(pos, rest_z) -> bool:
    """The object's centre is at its resting height on the table (not lifted)."""
    return bool(abs(pos[2] - rest_z) < REST_HEIGHT_TOL)


def tray_on(tray_pos, pad_xy, half) -> bool:
    """Tray base centre within `half` of the pad centre and resting on the table."""
    return within(tray_pos, pad_xy, half) and resting(tray_pos, TRAY_REST_Z)


def sponge_on(sponge_pos, pad_xy, half=SPONGE_PAD_HALF) -> bool:
    """Sponge centre within `half` of its pad centre and resting on the table."""
    return within(sponge_pos, pad_xy, half) and resting(sponge_pos, SPONGE_REST_Z)


def two_arm_success(tray_pos, sponge_pos, wiped, sponge_side) -> bool:
    """TwoArmPlaceWipe: tray back on the return pad (1.5 cm), sponge on its pad (8 x 6 cm), >= 60 % wiped."""
    return (
        tray_on(tray_pos, table_point(RETURN_PAD_OFFSET), TWO_ARM_TRAY_TOL)
        and sponge_on(sponge_pos, table_point(SPONGE_PAD_OFFSETS[sponge_side]), TWO_ARM_SPONGE_TOL)
        and coverage(wiped) >= COVERAGE_SUCCESS
    )


def place_success(tray_pos, mode: int) -> bool:
    """PlaceReturn: the tray ends within the target pad's half-size (mode 0/1 forward, 2/3 backward)."""
    if mode < 2:
        return tray_on(tray_pos, table_point(DEST_PAD_OFFSETS[mode]), DEST_PAD_HALF)
    return tray_on(tray_pos, table_point(RETURN_PAD_OFFSET), RETURN_PAD_HALF)


def wipe_success(sponge_pos, wiped, sponge_side: int) -> bool:
    """WipeReturn: >= 60 % wiped and the sponge back on its pad."""
    return (
        sponge_on(sponge_pos, table_point(SPONGE_PAD_OFFSETS[sponge_side]))
        and coverage(wiped) >= COVERAGE_SUCCESS
    )


def xy_error_cm(pos, target_xy) -> float:
    """Table-plane distance (cm) between an object's centre and a target point."""
    return float(100.0 * np.hypot(pos[0] - target_xy[0], pos[1] - target_xy[1]))


def wipe_subgoals(sponge_pos, wiped, sponge_side: int, sponge_tol=SPONGE_PAD_HALF) -> dict:
    """Where a wipe episode ended: wiped enough, sponge back on its pad, and the coverage itself."""
    covered = coverage(wiped)
    return {
        "wiped": covered >= COVERAGE_SUCCESS,
        "sponge_home": sponge_on(sponge_pos, table_point(SPONGE_PAD_OFFSETS[sponge_side]), sponge_tol),
        "coverage": covered,
    }


def place_subgoals(tray_pos, mode: int) -> dict:
    """Where a place-return episode ended: tray on its target pad, and its distance to the pad centre."""
    target = DEST_PAD_OFFSETS[mode] if mode < 2 else RETURN_PAD_OFFSET
    return {
        "tray_home": place_success(tray_pos, mode),
        "tray_error_cm": xy_error_cm(tray_pos, table_point(target)),
    }


def two_arm_subgoals(tray_pos, sponge_pos, wiped, sponge_side: int) -> dict:
    """The three parts of two_arm_success separately, with the tray's distance to the return marker."""
    home = table_point(RETURN_PAD_OFFSET)
    return {
        **wipe_subgoals(sponge_pos, wiped, sponge_side, TWO_ARM_SPONGE_TOL),
        "tray_home": tray_on(tray_pos, home, TWO_ARM_TRAY_TOL),
        "tray_error_cm": xy_error_cm(tray_pos, home),
    }


LIFTED = 0.03  # m above its resting height: an object counts as picked up
REACHED = 0.03  # m from an object's grasp point to an agent's finger-pad midpoint: the agent went for it
SPONGE_GRASP_ABOVE = 0.012  # m above the sponge centre: where the scripted grasp puts the pads


def bar_point(tray_pos) -> np.ndarray:
    """The centre of the tray's handle bar, from the centre of its base (where a grasp closes)."""
    return np.asarray(tray_pos, dtype=float) + np.array((0.0, 0.0, TRAY_BAR_Z - TRAY_REST_Z))


def sponge_grasp_point(sponge_pos) -> np.ndarray:
    """The sponge's upper half, where a grasp closes."""
    return np.asarray(sponge_pos, dtype=float) + np.array((0.0, 0.0, SPONGE_GRASP_ABOVE))


def partner_reaches(tray_pos, sponge_pos, pads) -> dict:
    """Whether an arm of the two-arm task is at its partner's object now: robot 0's finger pads
    (pads[0]) within REACHED of the sponge's grasp point, robot 1's (pads[1]) of the tray's bar. Each
    source skill is drawn to the object it was trained on; these show when an arm runs the other
    arm's skill (the wrapper ORs them over an episode, as the other milestones)."""
    return {
        "tray_arm_at_sponge": bool(np.linalg.norm(sponge_grasp_point(sponge_pos) - pads[0]) < REACHED),
        "sponge_arm_at_bar": bool(np.linalg.norm(bar_point(tray_pos) - pads[1]) < REACHED),
    }


def milestones(tray_pos=None, sponge_pos=None, two_arm: bool = False) -> dict:
    """What has happened by now, for the sub-goals an episode reached at any time (AlterEnv keeps the
    OR over its steps): the tray / sponge lifted, and in the two-arm task the tray off the dirt."""
    out = {}
    if tray_pos is not None:
        out["tray_lifted"] = bool(tray_pos[2] > TRAY_REST_Z + LIFTED)
        if two_arm:
            out["tray_cleared"] = tray_clear_of_dirt(tray_pos)
    if sponge_pos is not None:
        out["sponge_lifted"] = bool(sponge_pos[2] > SPONGE_REST_Z + LIFTED)
    return out


def tray_clear_of_dirt(tray_pos, margin=0.0) -> bool:
    """The tray's base no longer overlaps the dirt patch (plus margin) in the table plane."""
    return not within(
        tray_pos,
        TABLE_TOP[:2],
        (DIRT_HALF[0] + TRAY_BASE_HALF[0] + margin, DIRT_HALF[1] + TRAY_BASE_HALF[1] + margin),
    )
