"""Low-poly copies of the robots' visual meshes, for fast offscreen rendering on a CPU rasteriser.

The arms' visual meshes hold ~190,000 triangles for two Kinova3 arms with their grippers; on Mesa's
llvmpipe they cost ~80 % of a 128 x 128 frame (docs/simulation.md, "Rendering"). `simplify_xml`
gives every visual-only mesh geom (no collisions: contype = conaffinity = 0) its own copy of the
mesh, simplified by vertex clustering on a grid of `cell` metres, and leaves the collision geoms and
their meshes untouched: physics and the `state` observations are the same bit for bit (tested).

Vertex clustering: vertices that fall in the same grid cell merge into their mean; triangles whose
corners merge are dropped. It keeps the silhouette to within about one cell, which at 128 x 128 on
the shoulder cameras (~6 mm per pixel at 1 m) is about a pixel for the default 6 mm.

The simulation never sees the copies: `LowPolyView` is a second, render-only model compiled from the
simplified XML, posed from the live model's joint positions before every frame (`sync`), with the
live model's colours and non-mesh geom poses (the dirt tiles' visibility, the target pad's colour,
the sponge pad's position all change per episode). Physics and `state` observations cannot change.
"""

import xml.etree.ElementTree as ET

import mujoco
import numpy as np

DEFAULT_CELL = 0.006  # m: 190,548 -> 59,814 triangles for two Kinova3 arms
MIN_FACES = 300  # meshes with fewer triangles are kept as they are
_CACHE: dict[tuple[int, float], str] = {}


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex clustering: (vertices, faces) -> a mesh with one vertex per occupied `cell`-sized cube."""
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    keys = np.floor(vertices / cell).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, cluster, vertices)
    merged /= counts[:, None]
    tri = cluster[faces]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    tri = tri[keep]
    if len(tri) == 0:  # a mesh smaller than one cell: keep it whole
        return vertices, faces
    # the same triangle twice (any rotation of its corners) is drawn once
    canonical = _rotate_min_first(tri)
    _, first = np.unique(canonical, axis=0, return_index=True)
    tri = tri[np.sort(first)]
    used, remap = np.unique(tri, return_inverse=True)
    return merged[used], remap.reshape(-1, 3)


def _rotate_min_first(tri: np.ndarray) -> np.ndarray:
    """Each triangle's corners rotated (winding kept) so that the smallest index comes first."""
    shift = np.argmin(tri, axis=1)
    index = (np.arange(3)[None, :] + shift[:, None]) % 3
    return np.take_along_axis(tri, index, axis=1)


def _asset_frame_vertices(model: mujoco.MjModel, mesh_id: int) -> np.ndarray:
    """A compiled mesh's vertices back in the frame its asset was written in (scale applied).

    The compiler moves a mesh to its centroid and principal axes and stores that transform as
    mesh_pos / mesh_quat; undoing it lets the copy compile to the same place whatever its own axes."""
    start, count = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    local = np.asarray(model.mesh_vert[start : start + count], dtype=float)
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, model.mesh_quat[mesh_id])
    return local @ rotation.reshape(3, 3).T + model.mesh_pos[mesh_id]


def _faces(model: mujoco.MjModel, mesh_id: int) -> np.ndarray:
    start, count = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    return np.asarray(model.mesh_face[start : start + count])


def simplify_xml(xml: str, cell: float = DEFAULT_CELL) -> str:
    """The model XML with low-poly copies of the meshes of its visual-only geoms (cached per XML)."""
    key = (hash(xml), float(cell))
    if key not in _CACHE:
        _CACHE[key] = _simplify(xml, cell)
    return _CACHE[key]


def _simplify(xml: str, cell: float) -> str:
    model = mujoco.MjModel.from_xml_string(xml)
    root = ET.fromstring(xml)
    asset = root.find("asset")
    if asset is None:
        return xml
    geoms = {g.get("name"): g for g in root.iter("geom") if g.get("name") and g.get("mesh")}
    copies: dict[int, str] = {}
    for geom_id in visual_mesh_geoms(model):  # a geom that collides keeps its mesh: that is physics
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, geom_id)
        element = geoms.get(name)
        mesh_id = int(model.geom_dataid[geom_id])
        if element is None or model.mesh_facenum[mesh_id] < MIN_FACES:
            continue
        if mesh_id not in copies:
            vertices, faces = cluster_vertices(
                _asset_frame_vertices(model, mesh_id), _faces(model, mesh_id), cell
            )
            copy = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, mesh_id) + "_lowpoly"
            ET.SubElement(
                asset,
                "mesh",
                name=copy,
                vertex=" ".join(f"{x:.6g}" for x in vertices.reshape(-1)),
                face=" ".join(str(int(i)) for i in faces.reshape(-1)),
            )
            copies[mesh_id] = copy
        element.set("mesh", copies[mesh_id])
    return ET.tostring(root, encoding="unicode")


class LowPolyView:
    """A render-only copy of a live model with low-poly visual meshes; `sync` poses it like the live one."""

    def __init__(self, live: mujoco.MjModel, xml: str, cell: float = DEFAULT_CELL):
        self.model = mujoco.MjModel.from_xml_string(simplify_xml(xml, cell))
        for field in ("ngeom", "nbody", "nq", "ncam", "nlight", "nmat"):
            if getattr(self.model, field) != getattr(live, field):
                raise RuntimeError(
                    f"low-poly render model: {field} {getattr(self.model, field)} != {getattr(live, field)}"
                )
        self.data = mujoco.MjData(self.model)
        # geoms whose mesh was replaced keep their own (recompiled) frame offsets; all others follow
        # the live model, which the tasks edit between episodes
        self.kept = np.flatnonzero(self.model.geom_dataid == live.geom_dataid)

    def sync(self, live: mujoco.MjModel, data: mujoco.MjData) -> mujoco.MjData:
        """Pose the copy from `data` (the live model's state) and copy colours; returns its MjData."""
        self.model.geom_rgba[:] = live.geom_rgba
        self.model.mat_rgba[:] = live.mat_rgba
        self.model.geom_pos[self.kept] = live.geom_pos[self.kept]
        self.model.geom_quat[self.kept] = live.geom_quat[self.kept]
        self.model.body_pos[:] = live.body_pos
        self.model.body_quat[:] = live.body_quat
        self.data.qpos[:] = data.qpos
        self.data.mocap_pos[:] = data.mocap_pos
        self.data.mocap_quat[:] = data.mocap_quat
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        return self.data


def visual_mesh_geoms(model: mujoco.MjModel) -> list[int]:
    """Ids of the mesh geoms that take part in no collision (contype = conaffinity = 0)."""
    return [
        g
        for g in range(model.ngeom)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
        and not model.geom_contype[g]
        and not model.geom_conaffinity[g]
    ]


def triangle_count(model: mujoco.MjModel) -> int:
    """Triangles of the visual-only mesh geoms (what the low-poly copies reduce)."""
    return sum(int(model.mesh_facenum[model.geom_dataid[g]]) for g in visual_mesh_geoms(model))
