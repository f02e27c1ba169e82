"""Human-arm meshes for the viewer, from example-robot-data's ``human_description`` (an optional dependency).

The meshes are found through the installed ``example-robot-data`` distribution's file list
(they live under its cmeel prefix, ``share/example-robot-data/robots/human_description/meshes``),
never through a fixed path. Each mesh is read once from its binary STL, then scaled and oriented
onto a bone of the subject: the mesh's long axis (−Y in the human_description model) runs from the
bone's proximal to its distal joint, so the drawing follows the subject's bone lengths.

Frame 0 of the limb is the right arm's: X0 lateral, Y0 anterior, Z0 up (a right-handed frame with
the Garner & Pandy bone data). The human_description meshes use X anterior, Y up, Z to the right.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MESH_PACKAGE = "example-robot-data"
MESH_DIR_SUFFIX = "human_description/meshes"
MESH_FILES = ("upperarm_mesh.STL", "lowerarm_mesh.STL", "hand_mesh.STL", "torso_mesh.STL")

# human_description (X anterior, Y up, Z right) -> limb frame 0 (X right, Y anterior, Z up); det = +1.
HUMAN_TO_FRAME0 = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass(frozen=True)
class TriangleMesh:
    """Vertices (V, 3) and faces (F, 3) vertex indices; lengths in the mesh's own units."""

    vertices: np.ndarray
    faces: np.ndarray


def human_mesh_dir() -> Path | None:
    """The installed human_description mesh folder, or None if example-robot-data is missing or a needed mesh
    is missing or not a readable binary STL file."""
    try:
        dist = importlib.metadata.distribution(MESH_PACKAGE)
    except importlib.metadata.PackageNotFoundError:
        return None
    for f in dist.files or ():
        if f.name == MESH_FILES[0] and f.parent.as_posix().endswith(MESH_DIR_SUFFIX):
            folder = Path(str(dist.locate_file(f))).parent
            try:
                for name in MESH_FILES:
                    read_stl(folder / name)
            except (OSError, ValueError):
                return None
            return folder
    return None


def read_stl(path: Path) -> TriangleMesh:
    """A binary STL file as a shared-vertex triangle mesh (ValueError if it is not binary STL)."""
    raw = path.read_bytes()
    if len(raw) < 84:
        raise ValueError(f"'{path}' is too short to be a binary STL file")
    n = int.from_bytes(raw[80:84], "little")
    if len(raw) != 84 + 50 * n:
        raise ValueError(f"'{path}' is not a binary STL file ({len(raw)} bytes for {n} triangles)")
    record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
    corners = np.frombuffer(raw, dtype=record, count=n, offset=84)["corners"].reshape(-1, 3)
    vertices, index = np.unique(corners, axis=0, return_inverse=True)
    return TriangleMesh(vertices.astype(float), index.reshape(-1, 3).astype(np.uint32))


def along(
    mesh: TriangleMesh, p0: np.ndarray, p1: np.ndarray, width: np.ndarray, radius_m: float | None = None
) -> TriangleMesh:
    """``mesh`` laid from ``p0`` to ``p1`` (m, in a body frame): its −Y extent spans the segment exactly.

    The mesh's X axis (anterior in human_description) turns towards ``width`` (a body-frame direction,
    made perpendicular to the bone), and its cross-section is scaled so that its largest radius about
    the long axis is ``radius_m`` (default: the mesh's own proportions).
    """
    v = mesh.vertices
    top, bottom = v[:, 1].max(), v[:, 1].min()
    axis = np.asarray(p1, float) - np.asarray(p0, float)
    length = float(np.linalg.norm(axis))
    down = -axis / length  # the mesh's +Y goes here
    x = np.asarray(width, float) - np.dot(width, down) * down
    x /= np.linalg.norm(x)
    z = np.cross(x, down)
    centre_xz = np.array([(v[:, 0].max() + v[:, 0].min()) / 2, (v[:, 2].max() + v[:, 2].min()) / 2])
    rel_xz = v[:, [0, 2]] - centre_xz
    s = length / (top - bottom)
    cross = s if radius_m is None else radius_m / float(np.max(np.hypot(rel_xz[:, 0], rel_xz[:, 1])))
    local = np.column_stack([rel_xz[:, 0] * cross, (v[:, 1] - top) * s, rel_xz[:, 1] * cross])
    placed = np.asarray(p0, float) + local @ np.vstack([x, down, z])
    return TriangleMesh(placed, mesh.faces)


def placed(mesh: TriangleMesh, rotation: np.ndarray, scale: np.ndarray, origin_m: np.ndarray) -> TriangleMesh:
    """``mesh`` scaled by ``scale`` (m per mesh unit, one or per axis), then rotated by ``rotation`` and
    moved by ``origin_m`` (m)."""
    return TriangleMesh(np.asarray(origin_m, float) + scale * mesh.vertices @ np.asarray(rotation).T, mesh.faces)
