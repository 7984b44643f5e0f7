"""Seeded synthetic scan pairs for 3D registration, and their FPFH correspondences.

No 3DMatch download is possible here, so pairs are rendered from procedural scenes:

- rooms: a shell (floor, ceiling, walls with door and window openings, sometimes a partition wall),
  furniture built from primitives (tables, desks, chairs, sofas, beds, cabinets, bookshelves with books,
  lamps, plants, radiators, stacked boxes, pillars) and clutter at many sizes (boxes, spheres, cylinders,
  tori, cones, thin slabs) on the floor and on support surfaces; voxel 0.05 m, success at 0.30 m;
- objects: a single object (primitive compositions or scaled-down furniture) or a small table-top, about
  0.2-0.5 m across; voxel = 1/40 of the target's bounding-box diagonal, success at 10 % of it (the
  conventions of ``../shared/data/real/README.md``).

A scan is a short sweep of 1-3 depth frames from a virtual RGB-D camera (Open3D ``RaycastingScene`` on
CPU; Kinect-like 62 degree field of view), fused in its first camera's frame, with the Kinect v1 noise model
of Nguyen et al. (2012) (axial sigma 1.2 mm + 1.9 mm (z - 0.4 m)^2, lateral 0.8 px, scaled by 0.2-0.8 since
fragments fuse many frames), optional disparity quantization, random pixel dropout, holes, grazing-angle dropout and a range limit. The second scan is
rejection-sampled until the overlap (fraction of downsampled source points with a target point within
2 voxels under the ground truth) lies in [0.3, 0.9]; then a uniformly random rigid motion is applied to
the source so that the ground truth is arbitrary. Room scans live in their first camera's frame (as
3DMatch fragments); object scans in an object-centred frame (as turntable scans such as the bunny's).

``make_correspondence_pair`` turns a scan pair into the network's training data with the service's own
matching code (``hdcore.geometry.features.match_pointclouds``): FPFH nearest neighbours, labelled
inlier when ``||T x - x'|| < 2 v``. ``python -m hdcore.data.registration --split train --pairs 400 --out
data_cache/registration`` writes a split as one npz. Train and test seeds are disjoint integer ranges, so
their scenes are disjoint.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from hdcore.geometry.features import match_pointclouds, voxel_downsample
from hdcore.geometry.rigid import apply_transform, invert_transform, make_transform, random_rotation
from hdcore.tasks import RRE_MAX_DEG

__all__ = [
    "SPLIT_SEED_BASE",
    "CorrespondencePair",
    "ScanConfig",
    "ScanPair",
    "generate_scan_pair",
    "generate_split",
    "load_pairs",
    "main",
    "make_correspondence_pair",
    "save_pairs",
]

FORMAT_VERSION = 1
SPLIT_SEED_BASE = {"train": 0, "test": 10_000_000}  # pair i of a split uses seed base + i
INLIER_VOXELS = 2.0  # a correspondence is an inlier when ||T x - x'|| < 2 v (issue 5)
ROOM_VOXEL = 0.05  # metres: the 3DMatch voxel size
ROOM_RTE_MAX = 0.30  # metres: the 3DMatch success threshold
OBJECT_VOXEL_FRACTION = 1 / 40  # of the target's axis-aligned bounding-box diagonal
OBJECT_RTE_FRACTION = 0.10  # of the target's bounding-box diagonal
MAX_SCENES = 20  # scenes tried per pair before giving up


@dataclass(frozen=True)
class ScanConfig:
    """Rendering and sampling parameters of the generator (stored with every split for provenance).

    Attributes:
        width, height: depth image size in pixels.
        focal: focal length in pixels (196.875 at 240 x 180 is the Kinect's 525 at 640 x 480; the low
            resolution still gives several rays per voxel and keeps rendering cheap).
        frames: fused frames per scan, inclusive range.
        overlap: accepted overlap range (fraction of source points within 2 voxels of the target).
        object_fraction: probability that a pair is object-scale rather than a room.
        room_range: metres, the far range limit of room scans is drawn from this interval.
        object_range: metres, near and far range limits of object scans.
        room_near: metres, near range limit of room scans.
        noise_scale: multiplies the Nguyen et al. noise sigmas, drawn per pair from this interval; below
            one because 3DMatch-like fragments are fused from many frames (less noise than one frame).
        quantize_probability: chance that a pair uses Kinect v1 disparity quantization.
        pixel_dropout: per-pixel dropout probability, drawn per scan from this interval.
        max_holes: at most this many elliptic holes (dark / specular patches) per frame.
        room_points, object_points: accepted number of downsampled points per scan (inclusive range);
            bounds the correspondences per pair and the FPFH time.
        max_attempts: camera poses tried per pair before the scene is rebuilt.
        room_translation: metres, half-range of the random translation applied to a room's source scan
            (with the uniform random rotation).
        object_translation: the same for objects, in bounding-box diagonals.
    """

    width: int = 240
    height: int = 180
    focal: float = 196.875
    frames: tuple[int, int] = (1, 3)
    overlap: tuple[float, float] = (0.3, 0.9)
    object_fraction: float = 0.25
    room_range: tuple[float, float] = (3.5, 5.0)
    object_range: tuple[float, float] = (0.15, 1.5)
    room_near: float = 0.4
    noise_scale: tuple[float, float] = (0.2, 0.8)
    quantize_probability: float = 0.25
    pixel_dropout: tuple[float, float] = (0.0, 0.1)
    max_holes: int = 3
    room_points: tuple[int, int] = (2000, 8000)
    object_points: tuple[int, int] = (250, 8000)
    max_attempts: int = 40
    room_translation: float = 1.0
    object_translation: float = 0.25


@dataclass(frozen=True)
class ScanPair:
    """Two synthetic scans of one scene and their ground truth.

    Attributes:
        source: float32 [Ns, 3], metres, in the source frame (first source camera, then a random motion).
        target: float32 [Nt, 3], metres, in the first target camera's frame (rooms) or in an object-centred
            frame with the camera's axes and its origin at the aimed point (objects).
        T_target_source: float64 [4, 4], ``x_target = R x_source + t``.
        voxel_size: metres, the voxel size to register at.
        rre_max: degrees, success bound on the rotation error.
        rte_max: metres, success bound on the translation error.
        kind: ``"room"``, ``"object"`` or ``"tabletop"``.
        overlap: fraction of downsampled source points with a target point within 2 voxels under the GT.
        seed: the seed that reproduces the pair.
    """

    source: np.ndarray
    target: np.ndarray
    T_target_source: np.ndarray
    voxel_size: float
    rre_max: float
    rte_max: float
    kind: str
    overlap: float
    seed: int


@dataclass(frozen=True)
class CorrespondencePair:
    """FPFH correspondences of one pair with ground-truth labels (training / evaluation unit).

    Attributes:
        name: pair id (``"train-00012"``, or the real pair's name).
        source: float32 [N, 3], metres, source frame; row i is correspondence i's x.
        target: float32 [N, 3], metres, target frame; row i is correspondence i's x'.
        labels: bool [N], ``||T x - x'|| < 2 voxel_size``.
        T_target_source: float64 [4, 4].
        voxel_size: metres.
        rre_max: degrees; rte_max: metres (success bounds of this pair).
        kind: ``"room"``, ``"object"``, ``"tabletop"`` or the real pair's group.
        overlap: as in ``ScanPair`` (NaN when unknown).
        feature_seconds: wall time of downsampling + FPFH + matching for the pair.
    """

    name: str
    source: np.ndarray
    target: np.ndarray
    labels: np.ndarray
    T_target_source: np.ndarray
    voxel_size: float
    rre_max: float
    rte_max: float
    kind: str
    overlap: float = float("nan")
    feature_seconds: float = float("nan")

    @property
    def inlier_ratio(self) -> float:
        return float(self.labels.mean()) if len(self.labels) else 0.0


# ------------------------------------------------------------------------------------------ primitives


class _Mesh:
    """Accumulates posed primitives as parts (vertices, triangles indexing that part's vertices)."""

    def __init__(self) -> None:
        self.vertices: list[np.ndarray] = []
        self.triangles: list[np.ndarray] = []

    def add(self, mesh: o3d.geometry.TriangleMesh, R: np.ndarray, centre) -> None:
        self.vertices.append(np.asarray(mesh.vertices) @ R.T + np.asarray(centre, dtype=np.float64))
        self.triangles.append(np.asarray(mesh.triangles))

    def extend(self, other: _Mesh, R: np.ndarray, centre) -> None:
        """Add every part of ``other`` mapped by ``x -> R x + centre`` (R may include a scale)."""
        self.vertices += [
            vertices @ R.T + np.asarray(centre, dtype=np.float64) for vertices in other.vertices
        ]
        self.triangles += other.triangles

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        vertices = np.concatenate(self.vertices)
        return vertices.min(axis=0), vertices.max(axis=0)

    def scene(self) -> o3d.t.geometry.RaycastingScene:
        offsets = np.cumsum([0] + [len(v) for v in self.vertices[:-1]])
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(np.concatenate(self.vertices).astype(np.float32))
        triangles = np.concatenate([t + o for t, o in zip(self.triangles, offsets, strict=False)])
        mesh.triangle.indices = o3d.core.Tensor(triangles.astype(np.int32))
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(mesh)
        return scene


def _yaw(angle: float) -> np.ndarray:
    return Rotation.from_euler("z", angle).as_matrix()


def _box(mesh: _Mesh, size, centre, R=None) -> None:
    size = np.maximum(np.asarray(size, dtype=np.float64), 1e-3)
    box = o3d.geometry.TriangleMesh.create_box(*size)
    box.translate(-size / 2)
    mesh.add(box, np.eye(3) if R is None else R, centre)


def _cylinder(mesh: _Mesh, radius, height, centre, R=None) -> None:
    mesh.add(
        o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=20),
        np.eye(3) if R is None else R,
        centre,
    )


def _ellipsoid(mesh: _Mesh, radii, centre, R=None) -> None:
    sphere = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=10)
    sphere.vertices = o3d.utility.Vector3dVector(np.asarray(sphere.vertices) * np.asarray(radii))
    mesh.add(sphere, np.eye(3) if R is None else R, centre)


def _torus(mesh: _Mesh, radius, tube, centre, R=None) -> None:
    torus = o3d.geometry.TriangleMesh.create_torus(radius, tube, radial_resolution=24, tubular_resolution=10)
    mesh.add(torus, np.eye(3) if R is None else R, centre)


def _cone(mesh: _Mesh, radius, height, centre, R=None) -> None:
    cone = o3d.geometry.TriangleMesh.create_cone(radius, height, resolution=20)
    cone.translate((0.0, 0.0, -height / 2))
    mesh.add(cone, np.eye(3) if R is None else R, centre)


# ------------------------------------------------------------------------- furniture (local frames)
# Each builder returns (mesh, footprint half-extents (x, y), support surfaces [(x0, y0, x1, y1, z)]) in a
# local frame: footprint centred at the origin, floor at z = 0, facing -y (its back at +y).


def _table(rng, round_top=False):
    mesh = _Mesh()
    h = rng.uniform(0.45, 0.8)
    top = rng.uniform(0.025, 0.05)
    if round_top:
        r = rng.uniform(0.35, 0.6)
        _cylinder(mesh, r, top, (0, 0, h - top / 2))
        _cylinder(mesh, rng.uniform(0.03, 0.06), h - top, (0, 0, (h - top) / 2))
        _cylinder(mesh, rng.uniform(0.2, 0.3), 0.03, (0, 0, 0.015))
        return mesh, (r, r), [(-0.7 * r, -0.7 * r, 0.7 * r, 0.7 * r, h)]
    w, d = rng.uniform(0.6, 1.8), rng.uniform(0.5, 1.0)
    _box(mesh, (w, d, top), (0, 0, h - top / 2))
    leg = rng.uniform(0.03, 0.07)
    inset = rng.uniform(0.02, 0.1)
    for sx in (-1, 1):
        for sy in (-1, 1):
            centre = (sx * (w / 2 - inset - leg / 2), sy * (d / 2 - inset - leg / 2), (h - top) / 2)
            if rng.random() < 0.5:
                _box(mesh, (leg, leg, h - top), centre)
            else:
                _cylinder(mesh, leg / 2, h - top, centre)
    if rng.random() < 0.4:  # desk drawer block under one side
        dw = rng.uniform(0.3, 0.45)
        _box(mesh, (dw, d * 0.9, h * 0.75), (w / 2 - dw / 2 - inset, 0, h * 0.375 + 0.05 * h))
    return mesh, (w / 2, d / 2), [(-w / 2 + 0.05, -d / 2 + 0.05, w / 2 - 0.05, d / 2 - 0.05, h)]


def _chair(rng):
    mesh = _Mesh()
    s, h = rng.uniform(0.38, 0.5), rng.uniform(0.4, 0.48)
    _box(mesh, (s, s, 0.05), (0, 0, h))
    leg = rng.uniform(0.025, 0.045)
    for sx in (-1, 1):
        for sy in (-1, 1):
            _box(mesh, (leg, leg, h), (sx * (s / 2 - leg), sy * (s / 2 - leg), h / 2))
    back = rng.uniform(0.3, 0.5)
    _box(mesh, (s, 0.04, back), (0, s / 2 - 0.02, h + back / 2 + 0.03))
    return mesh, (s / 2, s / 2), [(-s / 3, -s / 3, s / 3, s / 3, h + 0.025)]


def _sofa(rng):
    mesh = _Mesh()
    w, d = rng.uniform(1.2, 2.3), rng.uniform(0.75, 1.0)
    seat = rng.uniform(0.38, 0.48)
    arm_w = rng.uniform(0.12, 0.25)
    _box(mesh, (w, d, seat), (0, 0, seat / 2))
    back = rng.uniform(0.35, 0.5)
    _box(mesh, (w, 0.2, back), (0, d / 2 - 0.1, seat + back / 2))
    for sx in (-1, 1):
        _box(mesh, (arm_w, d, 0.22), (sx * (w / 2 - arm_w / 2), 0, seat + 0.11))
    for _i in range(rng.integers(0, 3)):  # cushions
        _ellipsoid(mesh, (0.2, 0.08, 0.18), (rng.uniform(-w / 3, w / 3), d / 2 - 0.25, seat + 0.2))
    return mesh, (w / 2, d / 2), [(-w / 2 + arm_w, -d / 2 + 0.1, w / 2 - arm_w, d / 2 - 0.3, seat)]


def _bed(rng):
    mesh = _Mesh()
    w, length = rng.uniform(0.9, 1.8), rng.uniform(1.9, 2.1)
    h = rng.uniform(0.4, 0.6)
    _box(mesh, (w, length, h), (0, 0, h / 2))
    head = rng.uniform(0.5, 1.0)
    _box(mesh, (w + 0.04, 0.06, h + head), (0, length / 2 + 0.03, (h + head) / 2))
    for i in range(1 if w < 1.2 else 2):
        x = 0.0 if w < 1.2 else (-1) ** i * w / 4
        _ellipsoid(mesh, (min(0.3, w / 4), 0.18, 0.07), (x, length / 2 - 0.25, h + 0.05))
    return mesh, (w / 2, length / 2), [(-w / 2 + 0.1, -length / 2 + 0.1, w / 2 - 0.1, length / 2 - 0.5, h)]


def _cabinet(rng):
    mesh = _Mesh()
    w, d, h = rng.uniform(0.4, 1.4), rng.uniform(0.35, 0.6), rng.uniform(0.5, 2.0)
    _box(mesh, (w, d, h), (0, 0, h / 2))
    doors = int(rng.integers(1, 4))
    for i in range(doors):  # handles
        x = -w / 2 + (i + 0.5) * w / doors
        _cylinder(mesh, 0.01, 0.12, (x, -d / 2 - 0.015, h * rng.uniform(0.4, 0.8)))
    return mesh, (w / 2, d / 2), [(-w / 2 + 0.03, -d / 2 + 0.03, w / 2 - 0.03, d / 2 - 0.03, h)]


def _bookshelf(rng):
    mesh = _Mesh()
    w, d, h = rng.uniform(0.6, 1.4), rng.uniform(0.25, 0.4), rng.uniform(1.0, 2.2)
    t = 0.02
    for sx in (-1, 1):
        _box(mesh, (t, d, h), (sx * (w / 2 - t / 2), 0, h / 2))
    _box(mesh, (w, t, h), (0, d / 2 - t / 2, h / 2))
    shelves = int(rng.integers(3, 6))
    heights = np.linspace(0.0, h - t, shelves + 1)
    for z in heights:
        _box(mesh, (w - 2 * t, d - t, t), (0, -t / 2, z + t / 2))
    for z0, z1 in itertools.pairwise(heights):  # books
        x = -w / 2 + t
        while x < w / 2 - t - 0.05 and rng.random() < 0.93:
            bw = rng.uniform(0.015, 0.06)
            bh = min(rng.uniform(0.15, 0.32), z1 - z0 - t - 0.01)
            bd = rng.uniform(0.6, 0.95) * (d - t)
            if bh > 0.05:
                lean = Rotation.from_euler("y", rng.normal(0, 0.05)).as_matrix()
                _box(mesh, (bw, bd, bh), (x + bw / 2, -t / 2 + (d - t - bd) / 2 * 0.9, z0 + t + bh / 2), lean)
            x += bw + rng.uniform(0.0, 0.03) + (0.15 if rng.random() < 0.08 else 0.0)
    return mesh, (w / 2, d / 2), [(-w / 2 + t, -d / 2 + t, w / 2 - t, d / 2 - t, h)]


def _lamp(rng):
    mesh = _Mesh()
    h = rng.uniform(1.2, 1.8)
    _cylinder(mesh, rng.uniform(0.1, 0.16), 0.03, (0, 0, 0.015))
    _cylinder(mesh, 0.012, h, (0, 0, h / 2))
    shade = rng.uniform(0.12, 0.22)
    if rng.random() < 0.5:
        _cone(mesh, shade, 0.25, (0, 0, h))
    else:
        _cylinder(mesh, shade, 0.22, (0, 0, h))
    return mesh, (0.2, 0.2), []


def _plant(rng):
    mesh = _Mesh()
    pot_r, pot_h = rng.uniform(0.1, 0.2), rng.uniform(0.2, 0.4)
    _cylinder(mesh, pot_r, pot_h, (0, 0, pot_h / 2))
    for _ in range(rng.integers(3, 8)):
        r = rng.uniform(0.08, 0.2)
        _ellipsoid(
            mesh, (r, r, r * rng.uniform(0.7, 1.3)), (*rng.normal(0, pot_r, 2), pot_h + rng.uniform(0.1, 0.6))
        )
    return mesh, (pot_r + 0.15, pot_r + 0.15), []


def _radiator(rng):
    mesh = _Mesh()
    w, h = rng.uniform(0.6, 1.5), rng.uniform(0.4, 0.7)
    fins = int(w / 0.06)
    for i in range(fins):
        _box(mesh, (0.03, 0.08, h), (-w / 2 + (i + 0.5) * w / fins, 0, 0.15 + h / 2))
    return mesh, (w / 2, 0.05), []


def _boxes(rng):
    mesh = _Mesh()
    z, top = 0.0, None
    half = np.zeros(2)
    for _ in range(rng.integers(1, 4)):
        size = rng.uniform(0.2, 0.6, 3) * (0.8 if top is not None else 1.0)
        _box(mesh, size, (*rng.normal(0, 0.03, 2), z + size[2] / 2), _yaw(rng.normal(0, 0.3)))
        z += size[2]
        half = np.maximum(half, size[:2] / 2)
        top = size
    return mesh, tuple(half * 1.2), [(-top[0] / 3, -top[1] / 3, top[0] / 3, top[1] / 3, z)]


def _pillar(rng, height):
    mesh = _Mesh()
    if rng.random() < 0.5:
        s = rng.uniform(0.25, 0.5)
        _box(mesh, (s, s, height), (0, 0, height / 2))
    else:
        s = rng.uniform(0.12, 0.25)
        _cylinder(mesh, s, height, (0, 0, height / 2))
    return mesh, (s / 2 + 0.05, s / 2 + 0.05), []


_FURNITURE = {
    "table": (lambda rng, H: _table(rng), 3.0, False),
    "round_table": (lambda rng, H: _table(rng, round_top=True), 1.0, False),
    "chair": (lambda rng, H: _chair(rng), 3.0, False),
    "sofa": (lambda rng, H: _sofa(rng), 1.0, True),
    "bed": (lambda rng, H: _bed(rng), 0.7, True),
    "cabinet": (lambda rng, H: _cabinet(rng), 2.0, True),
    "bookshelf": (lambda rng, H: _bookshelf(rng), 1.5, True),
    "lamp": (lambda rng, H: _lamp(rng), 1.0, False),
    "plant": (lambda rng, H: _plant(rng), 1.0, False),
    "radiator": (lambda rng, H: _radiator(rng), 0.7, True),
    "boxes": (lambda rng, H: _boxes(rng), 1.5, False),
    "pillar": (lambda rng, H: _pillar(rng, H), 0.3, False),
}  # name: (builder, relative frequency, placed against a wall)


def _clutter(mesh: _Mesh, rng, size: float, centre, support_z: float) -> None:
    """One small object of about ``size`` metres resting at height ``support_z``."""
    kind = rng.choice(["box", "sphere", "cylinder", "torus", "cone", "slab", "mug", "bottle"])
    yaw = _yaw(rng.uniform(0, 2 * np.pi))
    x, y = centre
    if kind == "box":
        s = size * rng.uniform(0.4, 1.0, 3)
        _box(mesh, s, (x, y, support_z + s[2] / 2), yaw)
    elif kind == "sphere":
        r = size / 2 * rng.uniform(0.5, 1.0, 3)
        _ellipsoid(mesh, r, (x, y, support_z + r[2]), yaw)
    elif kind == "cylinder":
        r, h = size / 2 * rng.uniform(0.3, 1.0), size * rng.uniform(0.3, 1.2)
        if rng.random() < 0.3:  # lying on its side
            _cylinder(
                mesh, r, h, (x, y, support_z + r), yaw @ Rotation.from_euler("x", np.pi / 2).as_matrix()
            )
        else:
            _cylinder(mesh, r, h, (x, y, support_z + h / 2), yaw)
    elif kind == "torus":
        tube = size * rng.uniform(0.06, 0.15)
        _torus(mesh, size / 2 - tube, tube, (x, y, support_z + tube), yaw)
    elif kind == "cone":
        r, h = size / 2 * rng.uniform(0.4, 1.0), size * rng.uniform(0.5, 1.2)
        _cone(mesh, r, h, (x, y, support_z + h / 2), yaw)
    elif kind == "slab":
        s = size * np.array([rng.uniform(0.6, 1.5), rng.uniform(0.6, 1.5), rng.uniform(0.03, 0.1)])
        _box(mesh, s, (x, y, support_z + s[2] / 2), yaw)
    elif kind == "mug":
        r, h = size * rng.uniform(0.25, 0.4), size * rng.uniform(0.6, 1.0)
        _cylinder(mesh, r, h, (x, y, support_z + h / 2), yaw)
        handle = yaw @ Rotation.from_euler("x", np.pi / 2).as_matrix()
        _torus(mesh, h * 0.28, h * 0.06, (x, y, support_z + h / 2) + yaw @ np.array([r, 0, 0]), handle)
    else:  # bottle
        r, h = size * rng.uniform(0.15, 0.3), size * rng.uniform(0.7, 1.3)
        _cylinder(mesh, r, h * 0.65, (x, y, support_z + h * 0.325), yaw)
        _cone(mesh, r, h * 0.2, (x, y, support_z + h * 0.75), yaw)
        _cylinder(mesh, r * 0.35, h * 0.15, (x, y, support_z + h * 0.925), yaw)


def _scatter(mesh: _Mesh, rng, surface, count: int, sizes: tuple[float, float], R=None, offset=(0, 0, 0)):
    """Place ``count`` clutter objects on a local support rectangle (x0, y0, x1, y1, z) posed by R, offset."""
    x0, y0, x1, y1, z = surface
    if x1 <= x0 or y1 <= y0:
        return
    R = np.eye(3) if R is None else R
    for _ in range(count):
        size = float(np.exp(rng.uniform(*np.log(sizes))))
        local = _Mesh()
        _clutter(local, rng, size, (0.0, 0.0), 0.0)
        centre = R @ np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), z]) + np.asarray(offset)
        mesh.extend(local, R, centre)


# ------------------------------------------------------------------------------------------------ rooms


def _wall(mesh: _Mesh, rng, start, direction, length, height, thickness=0.1) -> None:
    """A wall from ``start`` along unit ``direction`` (xy), with random door / window openings."""
    openings = []  # (u0, u1, bottom, top) along the wall
    if rng.random() < 0.5 and length > 1.5:
        w = rng.uniform(0.8, 1.0)
        u = rng.uniform(0.2, length - w - 0.2)
        openings.append((u, u + w, 0.0, min(height - 0.1, rng.uniform(2.0, 2.2))))
    for _ in range(rng.integers(0, 3)):
        w = rng.uniform(0.6, 1.6)
        if length - w - 0.4 <= 0.2:
            continue
        u = rng.uniform(0.2, length - w - 0.2)
        if all(u + w + 0.2 < a or u > b + 0.2 for a, b, _, _ in openings):
            openings.append((u, u + w, rng.uniform(0.7, 1.0), min(height - 0.2, rng.uniform(1.8, 2.2))))
    cuts = sorted({0.0, length, *[o[0] for o in openings], *[o[1] for o in openings]})
    direction = np.asarray(direction, dtype=np.float64)
    normal = np.array([-direction[1], direction[0]])  # points into the room
    R = _yaw(np.arctan2(direction[1], direction[0]))
    for u0, u1 in itertools.pairwise(cuts):
        inside = [o for o in openings if o[0] <= u0 and u1 <= o[1]]
        spans = [(0.0, height)] if not inside else [(0.0, inside[0][2]), (inside[0][3], height)]
        for z0, z1 in spans:
            if z1 - z0 > 1e-3:
                xy = np.asarray(start) + direction * (u0 + u1) / 2 - normal * thickness / 2
                _box(mesh, (u1 - u0, thickness, z1 - z0), (*xy, (z0 + z1) / 2), R)
    for _ in range(rng.integers(1, 6)):  # pictures, boards, shelves on the wall
        w, h = rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.0)
        u = rng.uniform(w / 2, max(w / 2 + 1e-3, length - w / 2))
        if any(a - w / 2 < u < b + w / 2 for a, b, _, _ in openings):
            continue
        depth = rng.uniform(0.01, 0.05) if rng.random() < 0.7 else rng.uniform(0.15, 0.3)
        xy = np.asarray(start) + direction * u + normal * depth / 2
        _box(mesh, (w, depth, h), (*xy, rng.uniform(0.9, min(2.0, height - h / 2 - 0.05))), R)
    if rng.random() < 0.5:  # skirting board
        xy = np.asarray(start) + direction * length / 2 + normal * 0.01
        _box(mesh, (length, 0.02, 0.08), (*xy, 0.04), R)


def _room(rng) -> tuple[_Mesh, np.ndarray, list]:
    """A furnished room; returns (mesh, interior size (W, D, H), occupied footprints [(x, y, r)])."""
    mesh = _Mesh()
    W, D, H = rng.uniform(3.0, 8.0), rng.uniform(3.0, 7.0), rng.uniform(2.4, 3.2)
    _box(mesh, (W + 0.4, D + 0.4, 0.1), (W / 2, D / 2, -0.05))
    _box(mesh, (W + 0.4, D + 0.4, 0.1), (W / 2, D / 2, H + 0.05))
    corners = [(0, 0), (W, 0), (W, D), (0, D)]
    for i in range(4):  # counter-clockwise, so the left normal points inside
        a, b = np.array(corners[i], float), np.array(corners[(i + 1) % 4], float)
        _wall(mesh, rng, a, (b - a) / np.linalg.norm(b - a), np.linalg.norm(b - a), H)
    occupied: list[tuple[float, float, float]] = []
    if rng.random() < 0.3:  # partition wall making an L-shaped space
        length = rng.uniform(0.3, 0.6) * D
        x = rng.uniform(0.35, 0.65) * W
        _box(mesh, (0.1, length, H), (x, length / 2, H / 2))
        occupied += [(x, y, 0.3) for y in np.arange(0, length, 0.4)]
    for _ in range(rng.integers(0, 4)):  # ceiling lights
        _cylinder(
            mesh,
            rng.uniform(0.1, 0.3),
            0.05,
            (rng.uniform(0.5, W - 0.5), rng.uniform(0.5, D - 0.5), H - 0.025),
        )

    names = list(_FURNITURE)
    weights = np.array([_FURNITURE[n][1] for n in names])
    for _ in range(rng.integers(6, 20)):
        name = rng.choice(names, p=weights / weights.sum())
        builder, _, against_wall = _FURNITURE[name]
        local, (hx, hy), surfaces = builder(rng, H)
        radius = float(np.hypot(hx, hy))
        for _try in range(15):
            if against_wall:  # back to a random wall, facing into the room
                side = rng.integers(4)
                yaw = [0.0, np.pi / 2, np.pi, -np.pi / 2][side]  # rotates the local back (+y) onto the wall
                along = [W, D, W, D][side]
                u = rng.uniform(min(hx + 0.05, along / 2), max(along - hx - 0.05, along / 2))
                gap = hy + rng.uniform(0.0, 0.05)
                x, y = [(u, D - gap), (gap, u), (W - u, gap), (W - gap, D - u)][side]
            else:
                x, y = (
                    rng.uniform(radius * 0.7, W - radius * 0.7),
                    rng.uniform(radius * 0.7, D - radius * 0.7),
                )
                yaw = rng.uniform(0, 2 * np.pi)
            if all(np.hypot(x - ox, y - oy) > 0.7 * (radius + orad) for ox, oy, orad in occupied):
                break
        else:
            continue
        R = _yaw(yaw)
        mesh.extend(local, R, (x, y, 0.0))
        occupied.append((x, y, radius))
        for surface in surfaces:
            _scatter(mesh, rng, surface, int(rng.integers(2, 14)), (0.04, 0.3), R, (x, y, 0.0))
    for _ in range(rng.integers(10, 40)):  # floor clutter
        size = float(np.exp(rng.uniform(np.log(0.05), np.log(0.5))))
        x, y = rng.uniform(0.2, W - 0.2), rng.uniform(0.2, D - 0.2)
        _clutter(mesh, rng, size, (x, y), 0.0)
    return mesh, np.array([W, D, H]), occupied


# ---------------------------------------------------------------------------------------------- objects


def _object(rng) -> _Mesh:
    """A single object of random composition, unscaled (about 1 m), resting on z = 0."""
    mesh = _Mesh()
    style = rng.choice(["furniture", "composite", "clutter"])
    if style == "furniture":
        name = rng.choice(
            ["table", "round_table", "chair", "sofa", "bed", "cabinet", "bookshelf", "lamp", "plant"]
        )
        local, _, _ = _FURNITURE[name][0](rng, 1.0)
        mesh.extend(local, np.eye(3), (0, 0, 0))
    elif style == "clutter":
        _clutter(mesh, rng, 1.0, (0.0, 0.0), 0.0)
        for _ in range(rng.integers(0, 3)):
            _clutter(mesh, rng, rng.uniform(0.2, 0.5), rng.uniform(-0.5, 0.5, 2), 0.0)
    else:  # a core primitive with parts attached around it
        core = rng.uniform(0.3, 0.7, 3)
        _box(mesh, core, (0, 0, core[2] / 2), _yaw(rng.uniform(0, np.pi)))
        for _ in range(rng.integers(2, 6)):
            part = _Mesh()
            _clutter(part, rng, rng.uniform(0.15, 0.5), (0.0, 0.0), 0.0)
            direction = rng.normal(size=3)
            direction[2] = abs(direction[2])
            direction /= np.linalg.norm(direction)
            mesh.extend(part, random_rotation(rng), direction * core / 2 + (0, 0, core[2] / 2))
    return mesh


def _tabletop(rng) -> _Mesh:
    """A small board with a few objects on it, unscaled (board about 1 m)."""
    mesh = _Mesh()
    w, d = rng.uniform(0.7, 1.0), rng.uniform(0.5, 1.0)
    _box(mesh, (w, d, 0.05), (0, 0, -0.025))
    _scatter(
        mesh,
        rng,
        (-w / 2 + 0.1, -d / 2 + 0.1, w / 2 - 0.1, d / 2 - 0.1, 0.0),
        int(rng.integers(2, 7)),
        (0.12, 0.4),
    )
    return mesh


# ------------------------------------------------------------------------------------------- rendering


def _look_at(eye, centre, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world T (camera x right, y down, z forward)."""
    forward = np.asarray(centre, float) - np.asarray(eye, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(forward, (1.0, 0.0, 0.0))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return make_transform(np.stack([right, down, forward], axis=1), eye)


@dataclass(frozen=True)
class _Sensor:
    near: float
    far: float
    noise_scale: float
    quantize: bool
    dropout: float
    grazing: float  # |cos(incidence)| below this is never measured


@lru_cache(maxsize=4)
def _pixel_rays(width: int, height: int, focal: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel-centre offsets u, v [P] from the principal point and camera-frame rays [P, 3] with z = 1."""
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    u, v = u.ravel(), v.ravel()
    rays = np.stack([u / focal, v / focal, np.ones_like(u)], axis=1)
    for array in (u, v, rays):
        array.flags.writeable = False
    return u, v, rays


KINECT_DISPARITY_FB = 580.0 * 0.075  # px * m: focal times baseline of the Kinect v1 depth camera
KINECT_SUBPIXEL = 8  # disparity is measured in 1/8 px steps


def _render(scene, config: ScanConfig, T_world_camera: np.ndarray, sensor: _Sensor, rng) -> np.ndarray:
    """One noisy depth frame as float64 [K, 3] points in the camera frame."""
    u, v, directions = _pixel_rays(config.width, config.height, config.focal)
    R, eye = T_world_camera[:3, :3], T_world_camera[:3, 3]
    rays = np.empty((len(directions), 6), dtype=np.float32)
    rays[:, :3] = eye
    rays[:, 3:] = directions @ R.T  # z = 1 in the camera frame, so t_hit is the depth
    hits = scene.cast_rays(o3d.core.Tensor(rays))
    depth = hits["t_hit"].numpy()
    hit = np.flatnonzero((depth > sensor.near) & (depth < sensor.far))  # inf (no hit) fails the test
    depth = depth[hit].astype(np.float64)
    rays_hit = directions[hit]
    normals = hits["primitive_normals"].numpy()[hit] @ R  # camera frame
    cosine = np.abs(np.sum(normals * rays_hit, axis=1)) / np.linalg.norm(rays_hit, axis=1)
    keep = cosine > sensor.grazing
    keep &= rng.random(len(hit)) > sensor.dropout + 0.5 * (1 - cosine) ** 4  # oblique returns are weak
    for _ in range(rng.integers(0, config.max_holes + 1)):  # dark or specular patches
        cu, cv = (
            rng.uniform(-config.width / 2, config.width / 2),
            rng.uniform(-config.height / 2, config.height / 2),
        )
        ru, rv = rng.uniform(3, 25, 2)
        keep &= ((u[hit] - cu) / ru) ** 2 + ((v[hit] - cv) / rv) ** 2 > 1
    depth, rays_hit = depth[keep], rays_hit[keep]
    # Kinect v1 (Nguyen et al. 2012): axial sigma grows with depth squared; lateral 0.8 px.
    axial = sensor.noise_scale * (0.0012 + 0.0019 * np.maximum(depth - 0.4, 0.0) ** 2)
    depth = depth + rng.normal(size=len(depth)) * axial
    if sensor.quantize:  # the sensor measures disparity fb / z in 1/8 px steps
        disparity = np.round(KINECT_DISPARITY_FB / depth * KINECT_SUBPIXEL) / KINECT_SUBPIXEL
        depth = KINECT_DISPARITY_FB / np.maximum(disparity, 1.0 / KINECT_SUBPIXEL)
    points = rays_hit * depth[:, None]
    lateral = sensor.noise_scale * 0.8 * depth / config.focal
    points[:, :2] += rng.normal(size=(len(points), 2)) * lateral[:, None]
    return points


def _scan(
    scene, config: ScanConfig, T_world_camera: np.ndarray, sweep: list[np.ndarray], sensor, rng
) -> np.ndarray:
    """Fuse frames at ``T_world_camera @ step`` for every step of the sweep into the first camera frame."""
    parts = []
    for step in sweep:
        points = _render(scene, config, T_world_camera @ step, sensor, rng)
        parts.append(apply_transform(step, points) if len(points) else points)
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def _sweep(rng, config: ScanConfig, scale: float) -> list[np.ndarray]:
    """Relative poses of the frames of one scan (a short hand-held pan), first is the identity."""
    count = int(rng.integers(config.frames[0], config.frames[1] + 1))
    steps, current = [np.eye(4)], np.eye(4)
    yaw_rate, pitch_rate = rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1)  # radians per frame
    for _ in range(count - 1):
        R = Rotation.from_euler("yx", [yaw_rate, pitch_rate]).as_matrix()  # camera y is down: pan
        current = current @ make_transform(R, rng.normal(0, 0.04 * scale, 3))
        steps.append(current)
    return steps


def _overlap(source: np.ndarray, target: np.ndarray, T: np.ndarray, voxel: float) -> float:
    if len(source) == 0 or len(target) == 0:
        return 0.0
    distance, _ = cKDTree(target).query(
        apply_transform(T, source), k=1, distance_upper_bound=INLIER_VOXELS * voxel
    )
    return float(np.mean(np.isfinite(distance)))


def _sensor(rng, config: ScanConfig, near: float, far: float, noise_scale: float, quantize: bool) -> _Sensor:
    return _Sensor(
        near, far, noise_scale, quantize, rng.uniform(*config.pixel_dropout), rng.uniform(0.03, 0.15)
    )


def _room_pair(rng, config: ScanConfig):
    mesh, (W, D, H), occupied = _room(rng)
    scene = mesh.scene()
    noise, quantize = rng.uniform(*config.noise_scale), rng.random() < config.quantize_probability
    far = rng.uniform(*config.room_range)

    def free_position():
        for _ in range(50):
            p = np.array(
                [rng.uniform(0.4, W - 0.4), rng.uniform(0.4, D - 0.4), rng.uniform(1.0, min(1.9, H - 0.3))]
            )
            if all(np.hypot(p[0] - x, p[1] - y) > r + 0.2 for x, y, r in occupied):
                return p
        return None

    def camera(eye, aim):
        roll = Rotation.from_euler("z", rng.normal(0, 0.05)).as_matrix()
        return _look_at(eye, aim) @ make_transform(roll, np.zeros(3))

    def aim_from(eye):
        """Hand-held scans aim at furniture most of the time, else anywhere below the horizon."""
        if occupied and rng.random() < 0.75:
            x, y, _ = occupied[rng.integers(len(occupied))]
            aim = np.array([x, y, rng.uniform(0.2, 1.2)]) + rng.normal(0, 0.3, 3)
            if np.linalg.norm(aim[:2] - eye[:2]) > 0.5:
                return aim
        yaw, pitch = rng.uniform(0, 2 * np.pi), rng.uniform(-0.6, 0.1)
        return eye + np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])

    def sensor():
        return _sensor(rng, config, config.room_near, far, noise, quantize)
    for _ in range(config.max_attempts):
        eye = free_position()
        if eye is None:
            continue
        aim = aim_from(eye)
        T_source = camera(eye, aim)
        source = _scan(scene, config, T_source, _sweep(rng, config, 1.0), sensor(), rng)
        source_down = voxel_downsample(source, ROOM_VOXEL)
        if not config.room_points[0] <= len(source_down) <= config.room_points[1]:
            continue
        for _ in range(8):
            magnitude = rng.uniform(0.0, 1.0)  # how far the second scan moves away from the first
            step = rng.normal(size=2)
            eye2 = eye.copy()
            eye2[:2] += step / np.linalg.norm(step) * magnitude * rng.uniform(0.2, 2.5)
            eye2[2] = np.clip(eye2[2] + rng.normal(0, 0.15), 0.9, H - 0.2)
            if not (0.3 < eye2[0] < W - 0.3 and 0.3 < eye2[1] < D - 0.3):
                continue
            if not all(np.hypot(eye2[0] - x, eye2[1] - y) > r + 0.1 for x, y, r in occupied):
                continue
            aim2 = aim + rng.normal(0, 0.1 + 1.5 * magnitude, 3) * (1.0, 1.0, 0.3)
            if np.linalg.norm(aim2[:2] - eye2[:2]) < 0.3:
                continue
            T_target = camera(eye2, aim2)
            target = _scan(scene, config, T_target, _sweep(rng, config, 1.0), sensor(), rng)
            T = invert_transform(T_target) @ T_source
            target_down = voxel_downsample(target, ROOM_VOXEL)
            if not config.room_points[0] <= len(target_down) <= config.room_points[1]:
                continue
            overlap = _overlap(source_down, target_down, T, ROOM_VOXEL)
            if config.overlap[0] <= overlap <= config.overlap[1]:
                return source, target, T, ROOM_VOXEL, ROOM_RTE_MAX, "room", overlap, config.room_translation
    return None


def _object_pair(rng, config: ScanConfig):
    kind = "tabletop" if rng.random() < 0.4 else "object"
    mesh = _tabletop(rng) if kind == "tabletop" else _object(rng)
    low, high = mesh.bounds()
    scale = rng.uniform(0.2, 0.5) / np.linalg.norm(high - low)  # bounding-box diagonal 0.2-0.5 m
    centre = (low + high) / 2
    scaled = _Mesh()
    scaled.extend(mesh, np.eye(3) * scale, -centre * scale)
    scene = scaled.scene()
    diagonal = np.linalg.norm(high - low) * scale
    noise, quantize = rng.uniform(*config.noise_scale), rng.random() < config.quantize_probability
    near, far = config.object_range

    def camera(azimuth, elevation, distance):
        eye = distance * np.array(
            [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
        )
        aim = rng.normal(0, 0.05 * diagonal, 3)
        return _look_at(eye, aim), float(np.linalg.norm(aim - eye))

    def centred(points, depth):
        # Object scans are expressed in an object-centred frame (camera axes, origin at the aimed point on
        # the optical axis), like turntable / object scans (e.g. the Stanford bunny's): it keeps the
        # rotation-to-translation lever arm of the 10 %-of-diagonal success threshold object-sized.
        return points - np.array([0.0, 0.0, depth])

    for _ in range(config.max_attempts):
        azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(0.1, 1.2)
        distance = diagonal * rng.uniform(1.3, 2.5)
        T_source, depth_source = camera(azimuth, elevation, distance)
        source = _scan(
            scene,
            config,
            T_source,
            _sweep(rng, config, 0.1),
            _sensor(rng, config, near, far, noise, quantize),
            rng,
        )
        if len(source) < 50:
            continue
        for _ in range(8):
            T_target, depth_target = camera(
                azimuth + rng.choice([-1, 1]) * rng.uniform(0.2, 2.0),
                np.clip(elevation + rng.normal(0, 0.3), 0.05, 1.4),
                distance * rng.uniform(0.8, 1.25),
            )
            target = _scan(
                scene,
                config,
                T_target,
                _sweep(rng, config, 0.1),
                _sensor(rng, config, near, far, noise, quantize),
                rng,
            )
            if len(target) < 50:
                continue
            voxel = float(np.linalg.norm(target.max(axis=0) - target.min(axis=0))) * OBJECT_VOXEL_FRACTION
            source_down, target_down = voxel_downsample(source, voxel), voxel_downsample(target, voxel)
            low, high = config.object_points
            if not (low <= len(source_down) <= high and low <= len(target_down) <= high):
                continue
            T = invert_transform(T_target) @ T_source
            overlap = _overlap(source_down, target_down, T, voxel)
            if config.overlap[0] <= overlap <= config.overlap[1]:
                rte_max = voxel / OBJECT_VOXEL_FRACTION * OBJECT_RTE_FRACTION
                shift_source = make_transform(np.eye(3), (0.0, 0.0, -depth_source))
                shift_target = make_transform(np.eye(3), (0.0, 0.0, -depth_target))
                T = shift_target @ T @ invert_transform(shift_source)
                translation = config.object_translation * diagonal
                source, target = centred(source, depth_source), centred(target, depth_target)
                return source, target, T, voxel, rte_max, kind, overlap, translation
    return None


def generate_scan_pair(seed: int, kind: str | None = None, config: ScanConfig = ScanConfig()) -> ScanPair:
    """Render one synthetic scan pair; the same seed (and config) always gives the same pair.

    Args:
        seed: non-negative int; a new scene is built from it.
        kind: ``"room"`` or ``"object"`` (object-scale, single object or table-top); None draws it from
            the seed with probability ``config.object_fraction`` for objects.
        config: rendering and sampling parameters.

    Returns:
        ``ScanPair`` with the source moved by a uniformly random rotation and a translation uniform in
        ``[-r, r]^3`` (r = ``config.room_translation`` metres for rooms, ``config.object_translation`` times
        the bounding-box diagonal for objects).

    Raises:
        ValueError: if ``seed`` is negative or ``kind`` is unknown.
    """
    if int(seed) < 0:
        raise ValueError(f"seed must be a non-negative int, got {seed}")
    if kind not in (None, "room", "object"):
        raise ValueError(f"kind must be 'room', 'object' or None, got {kind!r}")
    rng = np.random.default_rng(int(seed))
    if kind is None:
        kind = "object" if rng.random() < config.object_fraction else "room"
    make = _object_pair if kind == "object" else _room_pair
    result = None
    for _ in range(MAX_SCENES):  # a scene without any valid pose pair is replaced by a fresh one
        result = make(rng, config)
        if result is not None:
            break
    if result is None:
        raise RuntimeError(
            f"no pair with overlap in {config.overlap} after {MAX_SCENES} scenes (seed {seed})"
        )
    source, target, T, voxel, rte_max, name, overlap, translation = result
    motion = make_transform(random_rotation(rng), rng.uniform(-translation, translation, 3))
    return ScanPair(
        source=apply_transform(motion, source).astype(np.float32),
        target=target.astype(np.float32),
        T_target_source=T @ invert_transform(motion),
        voxel_size=float(voxel),
        rre_max=RRE_MAX_DEG,
        rte_max=float(rte_max),
        kind=name,
        overlap=float(overlap),
        seed=int(seed),
    )


# ------------------------------------------------------------------------------------ correspondences


def make_correspondence_pair(
    source_cloud,
    target_cloud,
    T_target_source,
    voxel_size: float,
    *,
    name: str = "",
    mutual: bool = False,
    rre_max: float = RRE_MAX_DEG,
    rte_max: float = ROOM_RTE_MAX,
    kind: str = "",
    overlap: float = float("nan"),
) -> CorrespondencePair:
    """FPFH correspondences of two clouds, labelled by the ground truth.

    Uses ``hdcore.geometry.features.match_pointclouds`` (the service's code path): downsample at v,
    FPFH, nearest neighbour in feature space; correspondence (x, x') is an inlier when
    ``||T x - x'|| < 2 v``.

    Args:
        source_cloud: float [Ns, 3], metres, source frame.
        target_cloud: float [Nt, 3], metres, target frame.
        T_target_source: float [4, 4] ground truth.
        voxel_size: v in metres, > 0.
        name, kind, overlap: stored as given.
        mutual: mutual nearest neighbours only.
        rre_max, rte_max: success bounds stored with the pair (degrees, metres).

    Returns:
        ``CorrespondencePair`` with float32 points and the matching wall time.

    Raises:
        ValueError: on malformed clouds, transform or voxel size.
    """
    T = np.asarray(T_target_source, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_target_source must be a finite [4, 4] matrix, got shape {T.shape}")
    start = time.perf_counter()
    matches = match_pointclouds(source_cloud, target_cloud, voxel_size, mutual=mutual)
    seconds = time.perf_counter() - start
    residual = np.linalg.norm(apply_transform(T, matches.source_points) - matches.target_points, axis=1)
    return CorrespondencePair(
        name=name,
        source=matches.source_points.astype(np.float32),
        target=matches.target_points.astype(np.float32),
        labels=residual < INLIER_VOXELS * float(voxel_size),
        T_target_source=T,
        voxel_size=float(voxel_size),
        rre_max=float(rre_max),
        rte_max=float(rte_max),
        kind=kind,
        overlap=float(overlap),
        feature_seconds=seconds,
    )


def generate_split(
    split: str, num_pairs: int, *, config: ScanConfig = ScanConfig(), start: int = 0, progress: bool = False
) -> list[CorrespondencePair]:
    """Correspondence pairs ``start .. start + num_pairs - 1`` of a split (seed = ``SPLIT_SEED_BASE[split] + i``).

    Args:
        split: ``"train"`` or ``"test"`` (disjoint seed ranges, hence disjoint scenes).
        num_pairs: >= 0.
        config: generator parameters.
        start: index of the first pair.
        progress: show a tqdm bar.

    Returns:
        list of ``CorrespondencePair`` named ``f"{split}-{i:05d}"``.
    """
    if split not in SPLIT_SEED_BASE:
        raise ValueError(f"split must be one of {tuple(SPLIT_SEED_BASE)}, got {split!r}")
    if int(num_pairs) < 0:
        raise ValueError(f"num_pairs must be >= 0, got {num_pairs}")
    from tqdm import tqdm

    pairs = []
    for i in tqdm(range(start, start + int(num_pairs)), desc=f"registration {split}", disable=not progress):
        scan = generate_scan_pair(SPLIT_SEED_BASE[split] + i, config=config)
        pairs.append(
            make_correspondence_pair(
                scan.source,
                scan.target,
                scan.T_target_source,
                scan.voxel_size,
                name=f"{split}-{i:05d}",
                rre_max=scan.rre_max,
                rte_max=scan.rte_max,
                kind=scan.kind,
                overlap=scan.overlap,
            )
        )
    return pairs


def save_pairs(pairs: list[CorrespondencePair], path, *, metadata: dict | None = None) -> Path:
    """Write pairs to one npz: concatenated correspondences plus per-pair arrays.

    Keys: ``source``, ``target`` float32 [C, 3]; ``labels`` bool [C]; ``offsets`` int64 [P + 1] (pair p
    owns rows ``offsets[p]:offsets[p + 1]``); ``T_target_source`` float64 [P, 4, 4]; ``voxel_size``,
    ``rre_max``, ``rte_max``, ``overlap``, ``feature_seconds`` float64 [P]; ``name``, ``kind`` str [P];
    ``metadata`` (a JSON string: format version, generator config, command).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    offsets = np.concatenate([[0], np.cumsum([len(p.labels) for p in pairs])]).astype(np.int64)
    def stack(key, dtype):
        return np.array([getattr(p, key) for p in pairs], dtype=dtype)
    np.savez(
        path,
        source=np.concatenate([p.source for p in pairs]).astype(np.float32)
        if pairs
        else np.zeros((0, 3), np.float32),
        target=np.concatenate([p.target for p in pairs]).astype(np.float32)
        if pairs
        else np.zeros((0, 3), np.float32),
        labels=np.concatenate([p.labels for p in pairs]).astype(bool) if pairs else np.zeros(0, bool),
        offsets=offsets,
        T_target_source=stack("T_target_source", np.float64).reshape(-1, 4, 4),
        voxel_size=stack("voxel_size", np.float64),
        rre_max=stack("rre_max", np.float64),
        rte_max=stack("rte_max", np.float64),
        overlap=stack("overlap", np.float64),
        feature_seconds=stack("feature_seconds", np.float64),
        name=np.array([p.name for p in pairs], dtype=str),
        kind=np.array([p.kind for p in pairs], dtype=str),
        metadata=np.array(json.dumps({"format_version": FORMAT_VERSION, **(metadata or {})})),
    )
    return path


def load_pairs(path) -> list[CorrespondencePair]:
    """Read an npz written by ``save_pairs`` (no pickle) back into ``CorrespondencePair`` objects."""
    with np.load(Path(path), allow_pickle=False) as data:
        offsets = data["offsets"]
        source, target, labels = data["source"], data["target"], data["labels"]
        return [
            CorrespondencePair(
                name=str(data["name"][p]),
                source=source[offsets[p] : offsets[p + 1]],
                target=target[offsets[p] : offsets[p + 1]],
                labels=labels[offsets[p] : offsets[p + 1]],
                T_target_source=data["T_target_source"][p],
                voxel_size=float(data["voxel_size"][p]),
                rre_max=float(data["rre_max"][p]),
                rte_max=float(data["rte_max"][p]),
                kind=str(data["kind"][p]),
                overlap=float(data["overlap"][p]),
                feature_seconds=float(data["feature_seconds"][p]),
            )
            for p in range(len(offsets) - 1)
        ]


def main(argv: list[str] | None = None) -> int:
    """``python -m hdcore.data.registration --split train|test --pairs N --out DIR``: writes DIR/<split>.npz."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--split", choices=sorted(SPLIT_SEED_BASE), required=True)
    parser.add_argument("--pairs", type=int, required=True, help="number of pairs")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--start", type=int, default=0, help="index of the first pair")
    args = parser.parse_args(argv)
    config = ScanConfig()
    start = time.perf_counter()
    pairs = generate_split(args.split, args.pairs, config=config, start=args.start, progress=True)
    seconds = time.perf_counter() - start
    path = save_pairs(
        pairs,
        args.out / f"{args.split}.npz",
        metadata={
            "split": args.split,
            "seeds": [
                SPLIT_SEED_BASE[args.split] + args.start,
                SPLIT_SEED_BASE[args.split] + args.start + args.pairs,
            ],
            "config": asdict(config),
            "seconds": seconds,
            "command": f"python -m hdcore.data.registration --split {args.split} --pairs {args.pairs} --out {args.out}",
        },
    )
    counts = np.array([len(p.labels) for p in pairs])
    ratios = np.array([p.inlier_ratio for p in pairs])
    print(
        f"wrote {path}: {len(pairs)} pairs in {seconds:.0f} s; correspondences per pair median {np.median(counts):.0f}"
        f" (min {counts.min() if len(counts) else 0}, max {counts.max() if len(counts) else 0}); inlier ratio median"
        f" {np.median(ratios) if len(ratios) else 0:.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
