"""The scene container of the image-pair renderer and its mesh primitives (boxes, cylinders, spheres, terrain, trees).

A ``Scene`` holds legacy Open3D meshes, one material each (``hdcore.data.textures``); a mesh's texture is fixed in
its object's frame, so instances of one prototype that share a material look identical. World frame z up, metres;
yaw angles in degrees about z.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from hdcore.data.textures import KIND_SPOTS, make_material, random_material

__all__ = [
    "Scene",
    "add_textured_box",
    "add_tree",
    "box_mesh",
    "cylinder_mesh",
    "sphere_mesh",
    "sun_direction",
    "terrain_mesh",
    "tree_prototype",
    "yaw_matrix",
]


def _flat_ground(x, y):
    return 0.0


@dataclass
class Scene:
    """Meshes with one material each (row i of the material table belongs to geometry id i)."""

    meshes: list = field(default_factory=list)
    materials: list = field(default_factory=list)
    outdoor: bool = True
    light: np.ndarray = field(default_factory=lambda: np.array([0.3, 0.2, 0.9]))
    lamp: np.ndarray | None = None
    obstacles: list = field(default_factory=list)  # (x, y, radius): cameras stay out of these discs
    ground: Callable = _flat_ground  # ground height z(x, y) in metres, where transient objects stand
    transients: tuple[int, int] = (0, 3)  # per-view count range of objects seen in one view only
    transient_scale: float = 1.0  # their size (metres)
    movers: tuple[int, int] = (0, 3)  # count range of objects seen in both views that moved in between
    appearance: float = 0.4  # upper bound of the per-view texture change amplitude (relative to the texture)
    _tensor_meshes: list = field(default_factory=list, repr=False)

    def add(self, mesh: o3d.geometry.TriangleMesh, material: dict, obstacle: bool = False, anchor=None,
            yaw_deg: float = 0.0) -> None:
        """Adds a mesh; its texture is fixed in the object's frame (``anchor``, rotated by ``yaw_deg``)."""
        anchor = mesh.get_axis_aligned_bounding_box().get_center() if anchor is None else anchor
        self.meshes.append(mesh)
        self.materials.append(dict(material, anchor=np.asarray(anchor, np.float32),
                                   rotation=yaw_matrix(yaw_deg).astype(np.float32)))
        if obstacle:
            box = mesh.get_axis_aligned_bounding_box()
            lo, hi = box.get_min_bound(), box.get_max_bound()
            self.obstacles.append(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, np.linalg.norm(hi[:2] - lo[:2]) / 2))

    def free(self, point: np.ndarray, margin: float = 0.5) -> bool:
        """Whether ``point`` (world, metres; x and y used) is more than ``margin`` outside every obstacle disc."""
        return all(np.hypot(point[0] - x, point[1] - y) > r + margin for x, y, r in self.obstacles)

    def raycasting_scene(self, extra=()) -> o3d.t.geometry.RaycastingScene:
        """The meshes (then ``extra``) in a ray-casting scene; geometry id i = mesh i (then extra ones)."""
        if len(self._tensor_meshes) != len(self.meshes):  # converted once, reused by both views
            self._tensor_meshes = [o3d.t.geometry.TriangleMesh.from_legacy(mesh) for mesh in self.meshes]
        scene = o3d.t.geometry.RaycastingScene()
        for mesh in [*self._tensor_meshes, *(o3d.t.geometry.TriangleMesh.from_legacy(m) for m in extra)]:
            scene.add_triangles(mesh)
        return scene


def yaw_matrix(yaw_deg: float) -> np.ndarray:
    """Rotation [3, 3] by ``yaw_deg`` degrees about z."""
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_mesh(size, center, yaw_deg: float = 0.0, inward: bool = False) -> o3d.geometry.TriangleMesh:
    """A box of ``size`` (metres) centred at ``center``, yawed; ``inward`` flips its normals (a room)."""
    mesh = o3d.geometry.TriangleMesh.create_box(*size)
    mesh.translate(-np.asarray(size, float) / 2)
    if inward:  # a room seen from inside: flip the winding so that the normals point into the room
        mesh.triangles = o3d.utility.Vector3iVector(np.asarray(mesh.triangles)[:, ::-1].copy())
    mesh.rotate(yaw_matrix(yaw_deg), center=(0, 0, 0))
    return mesh.translate(center)


def cylinder_mesh(radius, height, base) -> o3d.geometry.TriangleMesh:
    """An upright cylinder standing on ``base`` (the centre of its bottom face)."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=32)
    return mesh.translate(np.asarray(base, float) + [0, 0, height / 2])


def sphere_mesh(radius, center) -> o3d.geometry.TriangleMesh:
    """A sphere of ``radius`` metres at ``center``."""
    return o3d.geometry.TriangleMesh.create_sphere(radius, resolution=24).translate(center)


def terrain_mesh(rng, extent: float, amplitude: float):
    """Height field z = h(x, y) (a few random sinusoids) as a mesh, and h itself for camera placement."""
    waves = [(rng.normal(size=2) * rng.uniform(0.005, 0.03), rng.uniform(0, 2 * np.pi)) for _ in range(4)]

    def height(x, y):
        return amplitude * sum(np.sin(k[0] * x + k[1] * y + p) for k, p in waves) / 2

    n = 61
    xs = np.linspace(-extent, extent, n)
    X, Y = np.meshgrid(xs, xs)
    vertices = np.stack([X.ravel(), Y.ravel(), height(X, Y).ravel()], axis=1)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    triangles = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(triangles))
    return mesh, height


def sun_direction(rng) -> np.ndarray:
    """Unit vector towards the sun, 20-70 degrees above the horizon."""
    elevation, azimuth = np.deg2rad(rng.uniform(20, 70)), rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])


def tree_prototype(rng) -> dict:
    """One tree design (trunk radius and height, crown radius, bark and leaf materials) to instance."""
    return {"trunk": (rng.uniform(0.2, 0.4), rng.uniform(2.0, 4.0)), "crown": rng.uniform(1.5, 3.5),
            "bark": random_material(rng, 0.05),
            "leaves": make_material(rng, KIND_SPOTS, 0.06, color2=rng.uniform([0.1, 0.3, 0.05], [0.3, 0.6, 0.2]))}


def add_tree(scene: Scene, tree: dict, x: float, y: float, ground: float) -> None:
    """An instance of ``tree`` standing at ``(x, y)`` on the ground height ``ground``."""
    (radius, trunk), crown = tree["trunk"], tree["crown"]
    scene.add(cylinder_mesh(radius, trunk, (x, y, ground)), tree["bark"], obstacle=True)
    scene.add(sphere_mesh(crown, (x, y, ground + trunk + crown * 0.8)), tree["leaves"])


def add_textured_box(scene: Scene, size, center, yaw: float, material: dict, obstacle: bool = True) -> None:
    """A box whose texture is anchored at its centre and turns with its yaw (degrees)."""
    scene.add(box_mesh(size, center, yaw), material, obstacle=obstacle, anchor=center, yaw_deg=yaw)
