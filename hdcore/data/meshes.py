"""Triangle-mesh primitives of the 3D scan scenes (rooms, furniture, objects) for ``hdcore.data.scan_pairs``.

``Mesh`` accumulates posed Open3D primitives as parts (vertices in metres, world frame z up) and turns them into an
Open3D ``RaycastingScene``; the ``add_*`` helpers pose one primitive by a rotation ``R`` [3, 3] and a centre [3].
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

__all__ = ["Mesh", "add_box", "add_cone", "add_cylinder", "add_ellipsoid", "add_torus", "yaw_rotation"]


class Mesh:
    """Accumulates posed primitives as parts (vertices, triangles indexing that part's vertices)."""

    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.triangles: list[np.ndarray] = []

    def add(self, mesh: o3d.geometry.TriangleMesh, R: np.ndarray, centre) -> None:
        """Add ``mesh`` mapped by ``x -> R x + centre`` (R [3, 3], centre [3] metres)."""
        self.vertices.append(np.asarray(mesh.vertices) @ R.T + np.asarray(centre, dtype=np.float64))
        self.triangles.append(np.asarray(mesh.triangles))

    def extend(self, other: Mesh, R: np.ndarray, centre) -> None:
        """Add every part of ``other`` mapped by ``x -> R x + centre`` (R may include a scale)."""
        self.vertices += [
            vertices @ R.T + np.asarray(centre, dtype=np.float64) for vertices in other.vertices
        ]
        self.triangles += other.triangles

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds ``(low [3], high [3])`` of every vertex (metres)."""
        vertices = np.concatenate(self.vertices)
        return vertices.min(axis=0), vertices.max(axis=0)

    def scene(self) -> o3d.t.geometry.RaycastingScene:
        """All parts as one triangle mesh (float32 vertices) in a new Open3D ``RaycastingScene``."""
        offsets = np.cumsum([0] + [len(v) for v in self.vertices[:-1]])
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(np.concatenate(self.vertices).astype(np.float32))
        triangles = np.concatenate([t + o for t, o in zip(self.triangles, offsets, strict=False)])
        mesh.triangle.indices = o3d.core.Tensor(triangles.astype(np.int32))
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(mesh)
        return scene


def yaw_rotation(angle: float) -> np.ndarray:
    """Rotation [3, 3] by ``angle`` radians about z."""
    return Rotation.from_euler("z", angle).as_matrix()


def add_box(mesh: Mesh, size, centre, R=None) -> None:
    """A box of ``size`` [3] metres (each side at least 1 mm) centred at ``centre``, rotated by R."""
    size = np.maximum(np.asarray(size, dtype=np.float64), 1e-3)
    box = o3d.geometry.TriangleMesh.create_box(*size)
    box.translate(-size / 2)
    mesh.add(box, np.eye(3) if R is None else R, centre)


def add_cylinder(mesh: Mesh, radius, height, centre, R=None) -> None:
    """A cylinder along its local z, centred at ``centre`` (20 segments)."""
    mesh.add(
        o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=20),
        np.eye(3) if R is None else R,
        centre,
    )


def add_ellipsoid(mesh: Mesh, radii, centre, R=None) -> None:
    """An ellipsoid of semi-axes ``radii`` [3] (a scaled sphere of resolution 10) centred at ``centre``."""
    sphere = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=10)
    sphere.vertices = o3d.utility.Vector3dVector(np.asarray(sphere.vertices) * np.asarray(radii))
    mesh.add(sphere, np.eye(3) if R is None else R, centre)


def add_torus(mesh: Mesh, radius, tube, centre, R=None) -> None:
    """A torus of ring ``radius`` and ``tube`` radius about its local z, centred at ``centre``."""
    torus = o3d.geometry.TriangleMesh.create_torus(radius, tube, radial_resolution=24, tubular_resolution=10)
    mesh.add(torus, np.eye(3) if R is None else R, centre)


def add_cone(mesh: Mesh, radius, height, centre, R=None) -> None:
    """A cone along its local z, its mid-height at ``centre`` (apex up)."""
    cone = o3d.geometry.TriangleMesh.create_cone(radius, height, resolution=20)
    cone.translate((0.0, 0.0, -height / 2))
    mesh.add(cone, np.eye(3) if R is None else R, centre)
