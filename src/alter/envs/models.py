"""MJCF pieces of the shared scene: table arena with pads and dirt tiles, handled tray, sponge, cameras.

All sizes come from alter.envs.scene. Visual-only elements (pads, tiles, pedestals) have contype =
conaffinity = 0 and sit in geom group 1, the group the shoulder cameras render.
"""

import numpy as np
from robosuite.models.arenas import TableArena
from robosuite.models.objects import BoxObject, CompositeObject
from robosuite.utils.mjcf_utils import add_to_dict, array_to_string, new_element, new_geom

from alter.envs import scene

TRAY_RGBA = (0.85, 0.25, 0.15, 1.0)
HANDLE_RGBA = (0.2, 0.2, 0.8, 1.0)
SPONGE_RGBA = (0.95, 0.85, 0.15, 1.0)
DIRT_RGBA = (0.35, 0.22, 0.08, 1.0)
TARGET_PAD_RGBA = (0.2, 0.75, 0.3, 1.0)
OTHER_PAD_RGBA = (0.6, 0.6, 0.6, 1.0)
RETURN_PAD_RGBA = (0.1, 0.4, 0.95, 1.0)
SPONGE_PAD_RGBA = (0.95, 0.55, 0.1, 1.0)
PEDESTAL_RGBA = (0.25, 0.25, 0.28, 1.0)
VISUAL = {"contype": 0, "conaffinity": 0, "group": 1}


def tile_name(index: int) -> str:
    return f"dirt_tile{index}"


def dest_pad_name(index: int) -> str:
    return f"dest_pad{index}"


def shoulder_camera_name(agent: int) -> str:
    return f"agent{agent}_shoulder"


class HandledTray(CompositeObject):
    """Base box with an inverted-U handle on top; the bar runs along the object's y axis.

    The object frame sits at the centre of its bounding box; `BASE_OFFSET` is the base centre in it.
    """

    def __init__(self, name="tray"):
        hx, hy, hz = scene.TRAY_BASE_HALF
        t = scene.TRAY_BAR_THICKNESS / 2
        height = 2 * hz + scene.TRAY_POST_HEIGHT
        total = np.array((hx, hy, height / 2))
        self.base_offset = np.array((0.0, 0.0, hz - height / 2))
        post_half_z = (scene.TRAY_POST_HEIGHT - 2 * t) / 2
        post_y = scene.TRAY_POST_SPACING / 2 - t
        args = {}
        parts = [
            ("base", (hx, hy, hz), (0.0, 0.0, hz), TRAY_RGBA),
            ("post0", (t, t, post_half_z), (0.0, -post_y, 2 * hz + post_half_z), HANDLE_RGBA),
            ("post1", (t, t, post_half_z), (0.0, post_y, 2 * hz + post_half_z), HANDLE_RGBA),
            ("bar", (t, scene.TRAY_POST_SPACING / 2, t), (0.0, 0.0, height - t), HANDLE_RGBA),
        ]
        for geom_name, half, centre, rgba in parts:
            add_to_dict(
                dic=args,
                geom_types="box",
                geom_locations=tuple(np.array(centre) - np.array((0.0, 0.0, height / 2))),
                geom_quats=(1, 0, 0, 0),
                geom_sizes=half,
                geom_names=geom_name,
                geom_rgbas=rgba,
                geom_frictions=(1.0, 0.005, 0.0001),
            )
        sites = [
            {
                "name": "base_centre",
                "pos": array_to_string(self.base_offset),
                "size": "0.002",
                "rgba": "0 0 0 0",
            }
        ]
        super().__init__(
            name=name,
            total_size=total,
            density=scene.TRAY_DENSITY,
            locations_relative_to_center=True,
            obj_types="all",
            sites=sites,
            **args,
        )


def make_sponge(name="sponge") -> BoxObject:
    return BoxObject(
        name=name,
        size=scene.SPONGE_HALF,
        density=scene.SPONGE_DENSITY,
        rgba=SPONGE_RGBA,
        friction=(1.5, 0.005, 0.0001),
    )


def _flat_box(name, offset_xy, half_xy, z, rgba):
    return new_geom(
        name=name,
        type="box",
        size=(half_xy[0], half_xy[1], scene.PAD_THICKNESS),
        pos=scene.table_point(offset_xy, z),
        rgba=rgba,
        **VISUAL,
    )


def build_arena(has_tray: bool, has_dirt: bool, slots, pedestals: bool) -> TableArena:
    """Table arena with the task's pads and dirt tiles (all visual only), and plain pedestals."""
    arena = TableArena(
        table_full_size=scene.TABLE_FULL_SIZE,
        table_friction=scene.TABLE_FRICTION,
        table_offset=scene.TABLE_TOP,
    )
    arena.set_origin([0, 0, 0])
    top = scene.TABLE_TOP_Z
    if has_tray:
        for i, offset in enumerate(scene.DEST_PAD_OFFSETS):
            arena.worldbody.append(
                _flat_box(
                    dest_pad_name(i), offset, scene.DEST_PAD_HALF, top + scene.PAD_THICKNESS, OTHER_PAD_RGBA
                )
            )
        arena.worldbody.append(
            _flat_box(
                "return_pad",
                scene.RETURN_PAD_OFFSET,
                scene.RETURN_PAD_HALF,
                top + scene.PAD_THICKNESS,
                RETURN_PAD_RGBA,
            )
        )
    if has_dirt:
        for i, (x, y) in enumerate(scene.TILE_CENTRES):
            arena.worldbody.append(
                new_geom(
                    name=tile_name(i),
                    type="box",
                    # a hair smaller than the tile so the grid reads as tiles in the images
                    size=(
                        scene.TILE_HALF[0] * 0.92,
                        scene.TILE_HALF[1] * 0.92,
                        scene.DIRT_TILE_THICKNESS / 2,
                    ),
                    pos=(x, y, top + 3 * scene.PAD_THICKNESS + scene.DIRT_TILE_THICKNESS / 2),
                    rgba=DIRT_RGBA,
                    **VISUAL,
                )
            )
        # one sponge pad, moved to the mode's side at every reset
        arena.worldbody.append(
            _flat_box(
                "sponge_pad",
                scene.SPONGE_PAD_OFFSETS[0],
                scene.SPONGE_PAD_HALF,
                top + scene.PAD_THICKNESS,
                SPONGE_PAD_RGBA,
            )
        )
    if pedestals:
        for slot in slots:
            base = scene.BASE_POS[slot]
            arena.worldbody.append(
                new_geom(
                    name=f"pedestal{slot}",
                    type="cylinder",
                    size=(scene.PEDESTAL_RADIUS, base[2] / 2),
                    pos=(base[0], base[1], base[2] / 2),
                    rgba=PEDESTAL_RGBA,
                    **VISUAL,
                )
            )
    return arena


def look_at_xyaxes(position, target) -> np.ndarray:
    """MuJoCo camera `xyaxes` (right, up) for a camera at `position` looking at `target` (z up)."""
    forward = np.asarray(target, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.concatenate([right, up])


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array(((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0)))


def add_shoulder_camera(robot_model, agent: int, slot: int) -> None:
    """Fixed RGB camera in the robot's base body: offset SHOULDER_OFFSET, looking at the table centre."""
    rot = yaw_matrix(scene.BASE_YAW[slot])
    target_in_base = rot.T @ (scene.SHOULDER_TARGET - scene.BASE_POS[slot])
    xyaxes = look_at_xyaxes(scene.SHOULDER_OFFSET, target_in_base)
    camera = new_element(
        "camera",
        name=shoulder_camera_name(agent),
        mode="fixed",
        pos=array_to_string(scene.SHOULDER_OFFSET),
        xyaxes=array_to_string(xyaxes),
        fovy=str(scene.SHOULDER_FOVY),
    )
    robot_model._elements["root_body"].append(camera)
