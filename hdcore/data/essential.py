"""Seeded calibrated image pairs of textured 3D scenes, and their SIFT matches with ground-truth labels.

The substitute for YFCC100M in the seed paper's Sec. 4.3 (no download is possible). Each pair is rendered from a
procedural scene ray cast with ``open3d.t.geometry.RaycastingScene``:

- scenes: ``landmark`` (YFCC-like: a building cluster with towers and domes on terrain, photographed from
  viewpoints 3-35 degrees apart around it), ``street`` (facades with windows along a street, forward and
  sideways walking motion), ``indoor`` (a room with furniture, posters and people; forward / sideways / mixed
  motion of 0.3-1.5 m) and ``objects`` (boxes, spheres and cylinders on a textured floor, orbiting cameras),
  drawn with probabilities ``SCENE_WEIGHTS`` (mostly outdoor, as YFCC100M);
- texture: 3D solid band-limited noise evaluated at the hit points (view-consistent by construction, so SIFT
  matches across views), shaped per material into fBm, spots, marble veins, tiles / bricks and facade windows;
  each noise band fades out where it would be finer than ~2 pixels (no aliasing, which would be view-dependent);
- what makes real matches wrong, so that ratio-test inlier ratios spread like YFCC's (here ~10-95 %, median
  ~55 %): repeated structure (buildings, towers, cars, furniture instanced from a few designs share their
  texture in the object frame; many facades and tile walls repeat one module exactly), objects seen in one
  view only (people, cars, bags) and objects that moved between the views, per-view changes of the
  surfaces' fine texture (weathering, wet / dry), of the illumination (time of day, lamps) and of the clouds;
- shading: Lambertian (view-independent) under a sun with ray-cast shadows outdoors, a lamp and ambient light
  indoors; photometric differences per image: exposure, white balance, gamma, vignetting, blur, Gaussian noise
  and JPEG compression;
- cameras: pinhole, width 480-800 px (aspect 4:3, 3:2 or 16:9), horizontal field of view 35-80 degrees, the
  principal point near the centre; the two cameras of a pair differ in K unless they are one video camera;
- ``hard=True`` (``render_pair``, ``--hard``) widens all of this toward what makes real pairs hard: the second
  camera rolled by up to 60 degrees and turned by up to 15, baselines up to 1.8x longer, fields of view
  30-95 degrees, exposure changes of up to 2x, more blur (some of it motion blur), contrast reduced down to
  35 % (low texture) and JPEG quality 30-90. Its draws come from a generator of their own, so the default
  pairs of a seed are unchanged.

``make_match_pair`` runs SIFT + a matcher (the ratio test by default; ``hdcore.geometry.matching.MATCHERS``),
normalizes the points and labels ground-truth inliers by the
squared symmetric epipolar distance < 1e-4 (seed paper, Eq. 3). ``python -m hdcore.data.essential --split
train|test --pairs N --out DIR`` writes ``DIR/<split>.npz``; train and test draw from disjoint seed streams and
different texture volumes, so test scenes are unseen.

Pose convention (``../shared/DESIGN.md``): ``x_cam2 = R @ x_cam1 + t``, ``E = [t]_x R``, ``t`` of unit norm. World
frame: z up, metres. Camera frame: x right, y down, z forward.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import torch
from scipy import ndimage
from tqdm import tqdm

from hdcore.geometry.epipolar import (
    GT_INLIER_THRESHOLD,
    essential_from_pose,
    normalize_points,
    symmetric_epipolar_distance,
)
from hdcore.geometry.matching import (
    DEFAULT_CONTRAST_THRESHOLD,
    DEFAULT_MAX_FEATURES,
    DEFAULT_RATIO,
    match_sift,
    matcher_options,
)

__all__ = [
    "MIN_GT_INLIERS",
    "MIN_MATCHES",
    "REAL_ROOT",
    "SCENE_KINDS",
    "SPLITS",
    "Camera",
    "EssentialPair",
    "RenderedPair",
    "generate_pairs",
    "load_pairs",
    "load_real_pairs",
    "main",
    "make_match_pair",
    "relative_pose",
    "render_pair",
    "save_example_figure",
    "save_pairs",
    "summarize",
]

SPLITS = {"train": 0, "test": 1}  # split -> index of its seed stream and texture volume
SCENE_KINDS = ("landmark", "street", "indoor", "objects")
SCENE_WEIGHTS = (0.45, 0.25, 0.18, 0.12)  # mostly YFCC-like outdoor photos
DEFAULT_BASE_SEED = 20200614  # the seed paper's CVPR 2020 date
MIN_MATCHES = 50  # a pair with fewer ratio-test matches is re-drawn
MIN_GT_INLIERS = 15  # ... or with fewer ground-truth inliers (no pose could be learned from it)
MIN_COVISIBLE = 0.3  # fraction of each image's pixels seen (unoccluded) by the other camera
FORMAT_VERSION = 1
REAL_ROOT = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"

_VOLUME_SIZE = 96  # texture volume cells per axis (periodic)
_BAND_SIGMAS = ((4.0, 8.0), (1.6, 3.2), (0.7, 1.4))  # difference-of-Gaussian bands, in cells
_OCTAVE = 6.0  # the coarse lookup samples the volume at 1/6 of the fine lookup's frequency
# Typical blob size of each of the 6 bands (coarse lookup's 3 bands, then the fine lookup's), in fine cells: a
# 1/f-like spectrum over a factor ~30 of scales, as natural surfaces have.
_BAND_FEATURE_CELLS = np.array([10.0 * _OCTAVE, 4.0 * _OCTAVE, 1.8 * _OCTAVE, 10.0, 4.0, 1.8], np.float32)
_LOWRES = 8  # pixel step of the quick visibility check
_INVALID = o3d.t.geometry.RaycastingScene.INVALID_ID
_KIND_FBM, _KIND_SPOTS, _KIND_MARBLE, _KIND_TILES, _KIND_FACADE = range(5)
_HORIZON = np.array([0.9, 0.6, 0.35], np.float32)  # sky colours (linear RGB)
_ZENITH = np.array([0.3, 0.5, 0.9], np.float32)


# ----------------------------------------------------------------------------------------------------- cameras
@dataclass(frozen=True)
class Camera:
    """A pinhole camera: ``x_cam = R_cw @ x_world + t_cw``, pixels ``~ K @ x_cam``.

    Attributes:
        K: float64 [3, 3] intrinsics in pixels (pixel centres at integers, origin at the top-left pixel).
        width, height: image size in pixels.
        R_cw: float64 [3, 3] world-to-camera rotation.
        center: float64 [3] camera centre in world coordinates (metres).
    """

    K: np.ndarray
    width: int
    height: int
    R_cw: np.ndarray
    center: np.ndarray

    @property
    def t_cw(self) -> np.ndarray:
        return -self.R_cw @ self.center


def relative_pose(camera1: Camera, camera2: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` with ``x_cam2 = R @ x_cam1 + t`` (t in metres, not normalized)."""
    R = camera2.R_cw @ camera1.R_cw.T
    return R, camera2.t_cw - R @ camera1.t_cw


def _look_at(center, target, roll_deg: float = 0.0) -> np.ndarray:
    forward = np.asarray(target, float) - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-6 else np.array([1.0, 0.0, 0.0])
    down = np.cross(forward, right)
    R_cw = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    c, s = np.cos(np.deg2rad(roll_deg)), np.sin(np.deg2rad(roll_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_cw


def _rotate_camera(R_cw: np.ndarray, yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Rotates a camera about its own axes (yaw about y = down, pitch about x, roll about z)."""
    y, p, r = np.deg2rad([yaw_deg, pitch_deg, roll_deg])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return (Rz @ Rx @ Ry).T @ R_cw


HARD_FOV_DEG = (30.0, 95.0)  # horizontal field of view of the hard pairs


def _sample_intrinsics(rng: np.random.Generator, fov_deg=(35.0, 80.0)) -> tuple[np.ndarray, int, int]:
    width = int(rng.integers(60, 101)) * 8  # 480-800 px
    aspect = rng.choice([4 / 3, 3 / 2, 16 / 9], p=[0.5, 0.3, 0.2])
    height = round(width / aspect / 8) * 8
    focal = width / 2 / np.tan(np.deg2rad(rng.uniform(*fov_deg)) / 2)
    cx = (width - 1) / 2 + rng.uniform(-0.02, 0.02) * width
    cy = (height - 1) / 2 + rng.uniform(-0.02, 0.02) * height
    return np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]]), width, height


# ------------------------------------------------------------------------------------------------------ scenes
def _flat_ground(x, y):
    return 0.0


@dataclass
class _Scene:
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
                                   rotation=_yaw_matrix(yaw_deg).astype(np.float32)))
        if obstacle:
            box = mesh.get_axis_aligned_bounding_box()
            lo, hi = box.get_min_bound(), box.get_max_bound()
            self.obstacles.append(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, np.linalg.norm(hi[:2] - lo[:2]) / 2))

    def free(self, point: np.ndarray, margin: float = 0.5) -> bool:
        return all(np.hypot(point[0] - x, point[1] - y) > r + margin for x, y, r in self.obstacles)

    def raycasting_scene(self, extra=()) -> o3d.t.geometry.RaycastingScene:
        """The meshes (then ``extra``) in a ray-casting scene; geometry id i = mesh i (then extra ones)."""
        if len(self._tensor_meshes) != len(self.meshes):  # converted once, reused by both views
            self._tensor_meshes = [o3d.t.geometry.TriangleMesh.from_legacy(mesh) for mesh in self.meshes]
        scene = o3d.t.geometry.RaycastingScene()
        for mesh in [*self._tensor_meshes, *(o3d.t.geometry.TriangleMesh.from_legacy(m) for m in extra)]:
            scene.add_triangles(mesh)
        return scene


def _material(rng: np.random.Generator, kind: int, cell_m: float, **params) -> dict:
    """Random texture placement (rotation, offset), cell size (metres per noise cell), two colours, a salt.

    Textures live in each object's own frame (see ``_Scene.add``), so instances of one prototype that share a
    material look identical, as repeated buildings, cars and chairs do: a source of confident false matches.
    """
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    # Strong albedo contrast (a dark and a bright tone of one hue): SIFT's DoG threshold needs ~10 grey levels.
    base = rng.uniform(0.45, 1.0, 3)
    tint = base * rng.uniform(0.05, 0.25) + rng.uniform(0, 0.05, 3)
    if rng.random() < 0.5:
        base, tint = tint, base
    # Spectral profile: relative weight of the 6 bands (coarse to fine), different per material.
    weights = (_BAND_FEATURE_CELLS / 10.0) ** rng.uniform(-0.4, 0.3) * rng.uniform(0.6, 1.0, 6)
    material = {"kind": kind, "transform": (rotation / cell_m).astype(np.float32), "cells_per_m": 1.0 / cell_m,
                "weights": (weights / np.sqrt(np.sum(weights**2)) * 1.6).astype(np.float32),
                "offset": rng.uniform(0, _VOLUME_SIZE, 3).astype(np.float32), "salt": int(rng.integers(1 << 20)),
                "color1": tint.astype(np.float32), "color2": base.astype(np.float32), "size": (1.0, 1.0), "fill": 0.6}
    material.update(params)
    return material


def _random_material(rng, cell_m: float, kinds=(_KIND_FBM, _KIND_SPOTS, _KIND_MARBLE, _KIND_TILES)) -> dict:
    """A material of one of ``kinds``; tiles get a tile size of 20-80 noise cells (repeated structure)."""
    kind = int(rng.choice(kinds))
    cell = cell_m * rng.uniform(0.6, 1.6)
    if kind == _KIND_TILES:
        return _material(rng, kind, cell, size=tuple(cell * rng.uniform(20, 80, 2)), fill=rng.uniform(0.04, 0.12),
                         modular=bool(rng.random() < 0.5))
    return _material(rng, kind, cell)


def _facade_material(rng) -> dict:
    # Real facades repeat one module (window and wall) or one panel; many of ours do so exactly.
    modular = bool(rng.random() < 0.6)
    if rng.random() < 0.5:  # brick or panel walls
        return _material(rng, _KIND_TILES, 0.06, size=(rng.uniform(0.6, 2.0), rng.uniform(0.4, 1.2)), fill=0.08,
                         modular=modular)
    return _material(rng, _KIND_FACADE, 0.08, size=(rng.uniform(2.5, 4.5), rng.uniform(2.8, 3.8)),
                     fill=rng.uniform(0.35, 0.65), modular=modular)


def _yaw_matrix(yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _box(size, center, yaw_deg: float = 0.0, inward: bool = False) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh.create_box(*size)
    mesh.translate(-np.asarray(size, float) / 2)
    if inward:  # a room seen from inside: flip the winding so that the normals point into the room
        mesh.triangles = o3d.utility.Vector3iVector(np.asarray(mesh.triangles)[:, ::-1].copy())
    mesh.rotate(_yaw_matrix(yaw_deg), center=(0, 0, 0))
    return mesh.translate(center)


def _cylinder(radius, height, base) -> o3d.geometry.TriangleMesh:
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius, height, resolution=32)
    return mesh.translate(np.asarray(base, float) + [0, 0, height / 2])


def _sphere(radius, center) -> o3d.geometry.TriangleMesh:
    return o3d.geometry.TriangleMesh.create_sphere(radius, resolution=24).translate(center)


def _terrain(rng, extent: float, amplitude: float):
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


def _sun(rng) -> np.ndarray:
    elevation, azimuth = np.deg2rad(rng.uniform(20, 70)), rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])


def _tree_prototype(rng) -> dict:
    return {"trunk": (rng.uniform(0.2, 0.4), rng.uniform(2.0, 4.0)), "crown": rng.uniform(1.5, 3.5),
            "bark": _random_material(rng, 0.05),
            "leaves": _material(rng, _KIND_SPOTS, 0.06, color2=rng.uniform([0.1, 0.3, 0.05], [0.3, 0.6, 0.2]))}


def _add_tree(scene: _Scene, tree: dict, x: float, y: float, ground: float) -> None:
    (radius, trunk), crown = tree["trunk"], tree["crown"]
    scene.add(_cylinder(radius, trunk, (x, y, ground)), tree["bark"], obstacle=True)
    scene.add(_sphere(crown, (x, y, ground + trunk + crown * 0.8)), tree["leaves"])


def _add_box(scene: _Scene, size, center, yaw: float, material: dict, obstacle: bool = True) -> None:
    scene.add(_box(size, center, yaw), material, obstacle=obstacle, anchor=center, yaw_deg=yaw)


def _landmark_scene(rng):
    ground_mesh, height = _terrain(rng, 250.0, rng.uniform(0.0, 3.0))
    scene = _Scene(light=_sun(rng), ground=height, transients=(0, 9), transient_scale=1.8, movers=(2, 10))
    scene.add(ground_mesh, _random_material(rng, 0.25, (_KIND_FBM, _KIND_SPOTS)), anchor=np.zeros(3))
    w, d, h = rng.uniform(12, 35), rng.uniform(12, 35), rng.uniform(8, 25)
    yaw = rng.uniform(0, 360)
    g0 = height(0.0, 0.0) - 0.5
    facade = _facade_material(rng)
    _add_box(scene, (w, d, h), (0, 0, g0 + h / 2), yaw, facade)
    if rng.random() < 0.5:
        scene.add(_sphere(0.35 * min(w, d), (0, 0, g0 + h)), _random_material(rng, 0.15))
    tower = (rng.uniform(1.5, 4.0), h * rng.uniform(1.1, 1.8), _random_material(rng, 0.12))  # identical towers
    corners = np.array([[w, d], [-w, d], [w, -d], [-w, -d]]) / 2 @ _yaw_matrix(yaw)[:2, :2].T
    for x, y in corners[rng.permutation(4)[: rng.integers(0, 5)]]:
        scene.add(_cylinder(tower[0], tower[1], (x, y, g0)), tower[2], obstacle=True, anchor=np.array([x, y, g0]))
    for _ in range(rng.integers(0, 4)):  # annexes in the main building's style
        a = rng.uniform(0, 2 * np.pi)
        size = (rng.uniform(5, 15), rng.uniform(5, 15), rng.uniform(4, 0.8 * h))
        _add_box(scene, size, (np.cos(a) * w * 0.6, np.sin(a) * d * 0.6, g0 + size[2] / 2), yaw, facade)
    prototypes = [((rng.uniform(8, 25), rng.uniform(8, 25), rng.uniform(6, 35)), _facade_material(rng))
                  for _ in range(rng.integers(2, 5))]
    for _ in range(rng.integers(6, 20)):  # surrounding city, a few building designs repeated
        a, r = rng.uniform(0, 2 * np.pi), rng.uniform(90, 160)
        x, y = r * np.cos(a), r * np.sin(a)
        size, material = prototypes[rng.integers(len(prototypes))]
        _add_box(scene, size, (x, y, height(x, y) - 0.5 + size[2] / 2), rng.choice([0, 90, 180, 270]) + a, material)
    trees = [_tree_prototype(rng) for _ in range(rng.integers(1, 4))]
    for _ in range(rng.integers(4, 20)):
        a, r = rng.uniform(0, 2 * np.pi), rng.uniform(max(w, d) * 0.8, 70)
        x, y = r * np.cos(a), r * np.sin(a)
        _add_tree(scene, trees[rng.integers(len(trees))], x, y, height(x, y))

    def cameras(rng):
        azimuth, distance = rng.uniform(0, 2 * np.pi), rng.uniform(30, 90)
        delta = np.deg2rad(rng.uniform(3, 35)) * rng.choice([-1, 1])
        poses = []
        for a, dist in ((azimuth, distance), (azimuth + delta, distance * rng.uniform(0.65, 1.4))):
            x, y = dist * np.cos(a), dist * np.sin(a)
            elevated = rng.random() < 0.2
            center = np.array([x, y, height(x, y) + (rng.uniform(5, 25) if elevated else rng.uniform(1.5, 2.5))])
            target = np.array([0, 0, g0 + rng.uniform(0.3, 0.8) * h]) + rng.normal(0, 3, 3)
            poses.append((center, _look_at(center, target, rng.normal(0, 3))))
        return poses

    return scene, cameras


def _street_scene(rng):
    ground_mesh, height = _terrain(rng, 250.0, rng.uniform(0.0, 0.5))
    scene = _Scene(light=_sun(rng), ground=height, transients=(0, 7), transient_scale=1.8, movers=(2, 10))
    scene.add(ground_mesh, _random_material(rng, 0.04, (_KIND_FBM, _KIND_SPOTS, _KIND_TILES)), anchor=np.zeros(3))
    half_width = rng.uniform(6, 14)
    prototypes = [((rng.uniform(6, 20), rng.uniform(10, 20), rng.uniform(6, 30)), _facade_material(rng))
                  for _ in range(rng.integers(3, 7))]
    for side in (-1, 1):  # row houses: a few designs repeated along the street
        x = -120.0
        while x < 120:
            (width, depth, h), material = prototypes[rng.integers(len(prototypes))]
            y = side * (half_width + rng.uniform(0, 3) + depth / 2)
            _add_box(scene, (width, depth, h), (x + width / 2, y, height(x, y) - 0.5 + h / 2), 90 - 90 * side,
                     material)
            x += width + rng.uniform(0, 4)
    trees = [_tree_prototype(rng) for _ in range(rng.integers(1, 3))]
    cars = [_random_material(rng, 0.04) for _ in range(rng.integers(1, 4))]
    for _ in range(rng.integers(5, 25)):
        x, y = rng.uniform(-80, 80), rng.choice([-1, 1]) * (half_width - rng.uniform(0.5, 2))
        if rng.random() < 0.5:
            _add_tree(scene, trees[rng.integers(len(trees))], x, y, height(x, y))
        else:  # a parked car
            _add_box(scene, (4.4, 1.8, 1.5), (x, y * 0.8, height(x, y) + 0.75), rng.choice([0, 180]) + rng.normal(0, 5),
                     cars[rng.integers(len(cars))])

    def cameras(rng):
        center = np.array([rng.uniform(-40, 30), rng.uniform(-0.4, 0.4) * half_width, 0.0])
        center[2] = height(*center[:2]) + rng.uniform(1.4, 2.2)
        yaw = rng.normal(0, 20) if rng.random() < 0.7 else rng.choice([-1, 1]) * rng.uniform(30, 70)
        R1 = _rotate_camera(_look_at(center, center + [1, 0, 0]), yaw, rng.uniform(-15, 5), rng.normal(0, 2))
        forward = R1[2] * [1, 1, 0] / np.linalg.norm(R1[2][:2])
        lateral = R1[0] * [1, 1, 0] / np.linalg.norm(R1[0][:2])
        center2 = center + forward * rng.uniform(0.5, 8) + lateral * rng.normal(0, 1.5)
        center2[2] = height(*center2[:2]) + rng.uniform(1.4, 2.2)
        R2 = _rotate_camera(R1, rng.normal(0, 12), rng.normal(0, 4), rng.normal(0, 2))
        return [(center, R1), (center2, R2)]

    return scene, cameras


def _indoor_scene(rng):
    W, D, H = rng.uniform(4, 9), rng.uniform(4, 9), rng.uniform(2.5, 3.3)
    scene = _Scene(outdoor=False, light=_sun(rng), lamp=np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), H - 0.3]),
                   transients=(1, 6), transient_scale=0.6, movers=(2, 7))
    wall = _random_material(rng, 0.008, (_KIND_FBM, _KIND_SPOTS, _KIND_MARBLE, _KIND_TILES))
    if wall["kind"] == _KIND_TILES:
        wall.update(size=(rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.6)), fill=0.05)
    scene.add(_box((W, D, H), (0, 0, H / 2), inward=True), wall)
    floor = (_material(rng, _KIND_TILES, 0.006, size=(rng.uniform(0.3, 0.8),) * 2, fill=0.05)
             if rng.random() < 0.5 else _random_material(rng, 0.008))
    scene.add(_box((W - 0.02, D - 0.02, 0.02), (0, 0, 0.01)), floor)
    furniture = [(rng.uniform([0.4, 0.4, 0.4], [1.8, 1.2, 2.0]), _random_material(rng, 0.006))
                 for _ in range(rng.integers(1, 4))]
    for _ in range(rng.integers(3, 10)):  # furniture (a few designs, repeated), kept off the cameras' centre
        size, material = furniture[rng.integers(len(furniture))]
        a = rng.uniform(0, 2 * np.pi)
        x, y = np.cos(a) * (W / 2 - 0.8) * rng.uniform(0.6, 1), np.sin(a) * (D / 2 - 0.8) * rng.uniform(0.6, 1)
        _add_box(scene, size, (x, y, size[2] / 2), rng.uniform(0, 90), material)
    for _ in range(rng.integers(0, 4)):
        a = rng.uniform(0, 2 * np.pi)
        x, y = np.cos(a) * (W / 2 - 0.6), np.sin(a) * (D / 2 - 0.6)
        if rng.random() < 0.5:
            scene.add(_cylinder(rng.uniform(0.1, 0.35), rng.uniform(0.3, 1.6), (x, y, 0)),
                      _random_material(rng, 0.006), obstacle=True)
        else:
            r = rng.uniform(0.1, 0.4)
            scene.add(_sphere(r, (x, y, r + rng.uniform(0, 1.2))), _random_material(rng, 0.005), obstacle=True)
    posters = [((rng.uniform(0.4, 1.5), 0.02, rng.uniform(0.4, 1.2)),
                _random_material(rng, 0.004, (_KIND_SPOTS, _KIND_FBM, _KIND_MARBLE))) for _ in range(rng.integers(1, 3))]
    for _ in range(rng.integers(2, 9)):  # posters and pictures on the walls, many the same
        size, material = posters[rng.integers(len(posters))]
        wall_index = rng.integers(4)
        along = rng.uniform(-0.35, 0.35) * (W if wall_index < 2 else D)
        z = rng.uniform(1.0, H - 0.4)
        if wall_index < 2:
            center, yaw = (along, (D / 2 - 0.015) * (1 if wall_index == 0 else -1), z), 180.0 * wall_index
        else:
            center, yaw = ((W / 2 - 0.015) * (1 if wall_index == 2 else -1), along, z), 90.0 + 180 * (wall_index - 2)
        _add_box(scene, size, center, yaw, material, obstacle=False)

    def cameras(rng):
        center = np.array([rng.uniform(-0.3, 0.3) * W, rng.uniform(-0.3, 0.3) * D, rng.uniform(1.1, 1.8)])
        R1 = _rotate_camera(_look_at(center, center + [1, 0, 0]), rng.uniform(0, 360), rng.uniform(-25, 5),
                            rng.normal(0, 2))
        motion = rng.choice(["forward", "sideways", "mixed"])
        step = rng.uniform(0.3, 1.5)
        direction = {"forward": R1[2] + rng.normal(0, 0.2, 3), "sideways": R1[0] * rng.choice([-1, 1])
                     + rng.normal(0, 0.2, 3), "mixed": rng.normal(size=3)}[motion]
        center2 = center + step * direction / np.linalg.norm(direction)
        center2 = np.clip(center2, [-W / 2 + 0.3, -D / 2 + 0.3, 0.4], [W / 2 - 0.3, D / 2 - 0.3, H - 0.3])
        yaw = rng.uniform(-35, 35) if motion != "sideways" else -np.sign(direction @ R1[0]) * rng.uniform(0, 35)
        R2 = _rotate_camera(R1, yaw, rng.uniform(-10, 10), rng.uniform(-5, 5))
        return [(center, R1), (center2, R2)]

    return scene, cameras


def _objects_scene(rng):
    scene = _Scene(outdoor=rng.random() < 0.5, light=_sun(rng), lamp=np.array([0.0, 0.0, 6.0]), transients=(0, 3),
                   transient_scale=0.5)
    scene.add(_box((40, 40, 0.1), (0, 0, -0.05)), _random_material(rng, 0.015, (_KIND_FBM, _KIND_SPOTS, _KIND_TILES)))
    prototypes = [(rng.integers(3), rng.uniform(0.3, 1.5, 3), _random_material(rng, 0.012))
                  for _ in range(rng.integers(2, 5))]
    for _ in range(rng.integers(3, 9)):  # a few object designs, repeated
        shape, size, material = prototypes[rng.integers(len(prototypes))]
        x, y = rng.uniform(-1.8, 1.8, 2)
        if shape == 0:
            _add_box(scene, size, (x, y, size[2] / 2), rng.uniform(0, 90), material, obstacle=False)
        elif shape == 1:
            r = size[0] / 2
            scene.add(_sphere(r, (x, y, r)), material, anchor=np.array([x, y, r]))
        else:
            scene.add(_cylinder(size[0] / 2.5, size[2], (x, y, 0)), material, anchor=np.array([x, y, 0.0]))

    def cameras(rng):
        azimuth, elevation, distance = rng.uniform(0, 2 * np.pi), rng.uniform(15, 50), rng.uniform(3, 8)
        delta = rng.uniform(5, 40) * rng.choice([-1, 1])
        poses = []
        for a, e, dist in ((azimuth, elevation, distance),
                           (azimuth + np.deg2rad(delta), elevation + rng.uniform(-10, 10), distance * rng.uniform(0.7, 1.3))):
            e = np.deg2rad(np.clip(e, 5, 65))
            center = dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
            poses.append((center, _look_at(center, rng.normal(0, 0.4, 3) + [0, 0, 0.3], rng.normal(0, 3))))
        return poses

    return scene, cameras


_SCENE_BUILDERS = {"landmark": _landmark_scene, "street": _street_scene, "indoor": _indoor_scene,
                   "objects": _objects_scene}


# ------------------------------------------------------------------------------------------------- rendering
@lru_cache(maxsize=2)
def _texture_volume(bank: int) -> torch.Tensor:
    """Periodic band-limited noise: float32 [1, 3, G + 1, G + 1, G + 1], one unit-variance band per channel.

    Pure function of ``bank`` (cached because it takes ~1 s); the extra plane repeats plane 0 so that trilinear
    interpolation wraps around.
    """
    white = np.random.default_rng([DEFAULT_BASE_SEED, 7, bank]).normal(size=(_VOLUME_SIZE,) * 3)
    bands = []
    for fine, coarse in _BAND_SIGMAS:
        band = ndimage.gaussian_filter(white, fine, mode="wrap") - ndimage.gaussian_filter(white, coarse, mode="wrap")
        bands.append((band - band.mean()) / band.std())
    volume = np.stack(bands).astype(np.float32)
    volume = np.pad(volume, ((0, 0), (0, 1), (0, 1), (0, 1)), mode="wrap")
    return torch.from_numpy(volume)[None]


def _sample_volume(volume: torch.Tensor, cells: np.ndarray) -> np.ndarray:
    """Trilinear lookup of the periodic volume at cell coordinates [P, 3]: float32 [P, 3]."""
    size = volume.shape[-1] - 1
    if len(cells) == 0:
        return np.zeros((0, 3), np.float32)
    grid = torch.remainder(torch.from_numpy(np.ascontiguousarray(cells, np.float32)), size) * (2.0 / size) - 1.0
    values = torch.nn.functional.grid_sample(volume, grid.view(1, 1, 1, -1, 3), mode="bilinear",
                                             align_corners=True)
    return values.view(3, -1).T.numpy()


def _hash(row: np.ndarray, col: np.ndarray, salt: int) -> np.ndarray:
    """Pseudo-random value in [0, 1) per integer cell (the classic sin-fract hash, in float64 for stability)."""
    value = row.astype(np.float64) * 12.9898 + col.astype(np.float64) * 78.233 + salt * 37.719
    return np.mod(np.sin(value) * 43758.5453, 1.0).astype(np.float32)


def _surface_uv(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """2D surface coordinates in metres: (x, y) on horizontal faces, (along, z) on vertical ones."""
    tangent = np.stack([-normals[:, 1], normals[:, 0]], axis=1)
    tangent /= np.maximum(np.sqrt(np.sum(tangent * tangent, axis=1, keepdims=True)), 1e-9)
    along = np.sum(points[:, :2] * tangent, axis=1)
    horizontal = np.abs(normals[:, 2]) > 0.7
    return np.stack([np.where(horizontal, points[:, 0], along), np.where(horizontal, points[:, 1], points[:, 2])], 1)


def _cast(scene: o3d.t.geometry.RaycastingScene, camera: Camera, step: int = 1) -> dict:
    """Rays through pixel centres (every ``step``-th pixel): depth (= z in camera), ids, normals, directions."""
    us, vs = np.meshgrid(np.arange(0, camera.width, step), np.arange(0, camera.height, step))
    pixels = np.stack([us.ravel(), vs.ravel(), np.ones(us.size)], axis=1)
    directions = pixels @ np.linalg.inv(camera.K).T @ camera.R_cw  # world directions with z_cam = 1
    rays = np.concatenate([np.broadcast_to(camera.center, directions.shape), directions], axis=1)
    hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)), nthreads=1)
    depth = hit["t_hit"].numpy().astype(np.float64)  # ray parameter = depth since z_cam of the ray is 1
    ids = hit["geometry_ids"].numpy()
    return {"shape": us.shape, "depth": np.where(ids == _INVALID, np.inf, depth), "ids": ids,
            "normals": hit["primitive_normals"].numpy().astype(np.float64), "directions": directions}


def _covisible_fraction(ray1: dict, camera1: Camera, ray2: dict, camera2: Camera, step: int) -> float:
    """Fraction of camera 1's sampled pixels whose surface point camera 2 sees unoccluded and inside its image."""
    valid = np.isfinite(ray1["depth"])
    points = camera1.center + ray1["depth"][valid, None] * ray1["directions"][valid]
    cam = points @ camera2.R_cw.T + camera2.t_cw
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = cam[:, :2] / z[:, None] * np.diag(camera2.K)[:2] + camera2.K[:2, 2]
    inside = (z > 0.05) & (uv[:, 0] >= 0) & (uv[:, 0] < camera2.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera2.height)
    h2, w2 = ray2["shape"]
    col = np.clip(np.nan_to_num(uv[:, 0]) / step, 0, w2 - 1).astype(int)
    row = np.clip(np.nan_to_num(uv[:, 1]) / step, 0, h2 - 1).astype(int)
    seen = inside & (np.abs(ray2["depth"].reshape(h2, w2)[row, col] - z) < 0.03 * z + 0.05)
    return float(seen.sum() / valid.size)


def _pattern(material: dict, cells, noise, fine, points, normals, depth, cosine, focal) -> np.ndarray:
    """Grey value in [0, 1] of one material at its pixels.

    ``noise`` is the material's weighted band sum (unit-ish variance, bands already faded by level of detail),
    ``fine`` the sum of the fine lookup's bands only (detail on tiles and windows).
    """
    kind = material["kind"]
    fbm = 0.5 + 0.5 * np.tanh(noise)
    if kind == _KIND_FBM:
        return fbm
    if kind == _KIND_SPOTS:
        return 0.1 + 0.8 / (1 + np.exp(-4 * noise))
    if kind == _KIND_MARBLE:
        return 0.5 + 0.3 * np.sin(cells[:, 0] * 0.3 + 2.0 * noise) + 0.2 * np.tanh(fine)
    # Tiles / bricks and facade windows on surface coordinates: repeated structure, as on real buildings.
    width, height = material["size"]
    uv = _surface_uv(points, normals) / np.array([width, height], np.float32)
    row = np.floor(uv[:, 1])
    shift = 0.5 * np.mod(row, 2) if kind == _KIND_TILES else 0.0
    col = np.floor(uv[:, 0] + shift)
    fu, fv = uv[:, 0] + shift - col, uv[:, 1] - row
    cell_px = height * focal / np.maximum(depth, 1e-6) * np.maximum(cosine, 0.2)
    brick = _hash(row, col, material["salt"])
    fill = material["fill"]
    if kind == _KIND_TILES:
        structure = np.clip(cell_px * fill - 1.0, 0, 1)  # fades out where the grout would be under ~1-2 px
        grout = np.minimum(np.minimum(fu, 1 - fu), np.minimum(fv, 1 - fv)) < fill / 2
        pattern = np.where(grout, 0.1, 0.3 + 0.45 * brick + 0.15 * np.tanh(fine))
        return structure * pattern + (1 - structure) * fbm
    structure = np.clip(cell_px / 4.0 - 1.0, 0, 1)  # fades out where a window cell is under ~4-8 px
    margin = (1 - fill) / 2
    window = (fu > margin) & (fu < 1 - margin) & (fv > margin * 0.8) & (fv < 1 - margin * 1.2)
    window &= np.abs(normals[:, 2]) < 0.5
    plaster = 0.6 + 0.35 * np.tanh(noise)
    facade = np.where(window, 0.03 + 0.06 * brick + 0.05 * np.tanh(fine), plaster)
    return structure * facade + (1 - structure) * (plaster * (1 - fill**2) + 0.1 * fill**2)


@dataclass(frozen=True)
class _Lighting:
    """One view's illumination: photos of a pair may be taken at other times of day, lamps switched."""

    sun: np.ndarray  # unit direction towards the sun (world)
    sun_strength: float
    ambient: float
    lamp: np.ndarray | None  # indoor point light position (world), None outdoors
    lamp_strength: float
    cloud_offset: np.ndarray  # clouds drift between photos
    appearance: float = 0.0  # amplitude of this view's own texture change (weathering, wet / dry, season)
    appearance_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _lighting(scene: _Scene, rng, base: _Lighting | None = None) -> _Lighting:
    """The first view's lighting, or (given ``base``) a second view's: the same or changed, at random."""
    if base is None:  # most photo pairs show the same surfaces; some were taken a season or a rain apart
        appearance = scene.appearance * rng.uniform() ** 2 if rng.random() < 0.6 else 0.0
    else:
        appearance = base.appearance
    offset = rng.uniform(0, _VOLUME_SIZE, 3)
    if base is not None and rng.random() < 0.4:
        return _Lighting(base.sun, base.sun_strength, base.ambient, base.lamp, base.lamp_strength,
                         base.cloud_offset + rng.normal(0, 2, 3), appearance, offset)
    sun = scene.light if base is None else _sun(rng)
    lamp = None if scene.lamp is None else scene.lamp + (0 if base is None else rng.normal(0, 0.5, 3))
    return _Lighting(sun, rng.uniform(0.4, 1.1), rng.uniform(0.2, 0.45), lamp,
                     rng.uniform(0.0, 1.2), rng.uniform(0, _VOLUME_SIZE, 3), appearance, offset)


def _shade(scene: _Scene, raycaster, camera: Camera, ray: dict, volume, lighting: _Lighting) -> np.ndarray:
    """Linear RGB radiance float32 [H, W, 3] of a full-resolution cast."""
    # Work on hit pixels sorted by material, so that each material's pixels are one contiguous slice.
    depth_all = ray["depth"].astype(np.float32)
    hit_index = np.flatnonzero(np.isfinite(depth_all))
    order = hit_index[np.argsort(ray["ids"][hit_index], kind="stable")]
    ids = ray["ids"][order]
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]]) if len(ids) else np.zeros(0, int)
    slices = [(int(ids[i]), slice(i, j)) for i, j in zip(starts, np.r_[starts[1:], len(ids)], strict=False)]
    depth = depth_all[order]
    directions = ray["directions"][order].astype(np.float32)
    unit = directions / np.sqrt(np.einsum("pi,pi->p", directions, directions))[:, None]
    points = camera.center.astype(np.float32) + depth[:, None] * directions
    normals = ray["normals"][order].astype(np.float32)
    facing = np.einsum("pi,pi->p", normals, unit)
    normals *= np.where(facing > 0, -1.0, 1.0).astype(np.float32)[:, None]
    cosine = np.maximum(np.abs(facing), 0.2)
    local_points, local_normals = np.empty_like(points), np.empty_like(normals)
    cells = np.empty_like(points)
    for m, part in slices:  # object frames: instances of one prototype look the same
        material = scene.materials[m]
        local_points[part] = (points[part] - material["anchor"]) @ material["rotation"]
        local_normals[part] = normals[part] @ material["rotation"]
        texture_points = local_points[part]
        if material.get("modular"):  # every tile / facade module has the same texture (built from one design)
            uv = _surface_uv(texture_points, local_normals[part])
            size = np.array(material["size"], np.float32)
            texture_points = np.zeros_like(texture_points)
            texture_points[:, :2] = np.mod(uv + size / 2 * (np.floor(uv[:, 1:2] / size[1]) % 2) * [1, 0], size)
        cells[part] = texture_points @ material["transform"].T + material["offset"]
    # Two lookups, _OCTAVE apart in scale, give 6 bands.
    fine = _sample_volume(volume, cells)
    if lighting.appearance > 0:  # this view's own change of the surfaces' detail: a view-specific solid noise
        fine += lighting.appearance * _sample_volume(volume, cells + lighting.appearance_offset)
    bands = np.concatenate([_sample_volume(volume, cells / _OCTAVE), fine], axis=1)
    # Level of detail: the pixel footprint in cells, stretched on oblique surfaces; bands finer than ~2 px fade
    # to their mean (zero), as a mip-map would, so that nothing aliases.
    footprint_m = depth / camera.K[0, 0] / cosine
    albedo = np.empty_like(points)
    for m, part in slices:
        material = scene.materials[m]
        alpha = np.clip(_BAND_FEATURE_CELLS / (footprint_m[part, None] * (1.5 * material["cells_per_m"])) - 1.0, 0, 1)
        weighted = bands[part] * alpha * material["weights"]
        value = _pattern(material, cells[part], weighted.sum(1), weighted[:, 3:].sum(1), local_points[part],
                         local_normals[part], depth[part], cosine[part], camera.K[0, 0])
        value = np.clip(value, 0.02, 1.0)[:, None]
        albedo[part] = material["color1"] + (material["color2"] - material["color1"]) * value
    # Lambertian shading: view-independent, so both cameras see the same radiance at a surface point.
    diffuse = np.clip(normals @ lighting.sun.astype(np.float32), 0, None)
    if scene.outdoor:
        lit = np.flatnonzero(diffuse > 0)
        origins = points[lit] + normals[lit] * 1e-3 * np.maximum(depth[lit, None], 1.0)
        rays = np.concatenate([origins, np.broadcast_to(lighting.sun, origins.shape)], 1).astype(np.float32)
        occluded = raycaster.test_occlusions(o3d.core.Tensor(rays), tnear=1e-3, nthreads=1).numpy().astype(bool)
        diffuse[lit[occluded]] = 0.0
        irradiance = lighting.ambient + 0.15 * (0.5 + 0.5 * normals[:, 2]) + lighting.sun_strength * diffuse
    else:
        to_lamp = lighting.lamp.astype(np.float32) - points
        distance = np.sqrt(np.einsum("pi,pi->p", to_lamp, to_lamp))
        lamp = np.clip(np.einsum("pi,pi->p", normals, to_lamp) / np.maximum(distance, 1e-6), 0, None)
        irradiance = (lighting.ambient + 0.3 * lighting.sun_strength * diffuse
                      + lighting.lamp_strength * lamp / (1 + (distance / 3) ** 2))
    radiance = np.empty((len(depth_all), 3), np.float32)
    radiance[order] = albedo * irradiance[:, None]
    sky = np.flatnonzero(~np.isfinite(depth_all))
    if len(sky):  # a camera-independent dome (clouds at infinity) that drifts between photos
        sky_unit = ray["directions"][sky].astype(np.float32)
        sky_unit /= np.sqrt(np.einsum("pi,pi->p", sky_unit, sky_unit))[:, None]
        coarse = _sample_volume(volume, (sky_unit * 60.0 + lighting.cloud_offset) / _OCTAVE)
        cloud = (1 / (1 + np.exp(-3 * (coarse[:, 0] + 0.5 * coarse[:, 1]) + 2)))[:, None]
        colour = _HORIZON + (_ZENITH - _HORIZON) * np.clip(sky_unit[:, 2:3], 0, 1) ** 0.5
        radiance[sky] = (colour * (1 - cloud) + 0.95 * cloud) * (1.0 if scene.outdoor else 0.1)
    return radiance.reshape(*ray["shape"], 3)


def _develop(radiance: np.ndarray, rng, hard_rng=None) -> np.ndarray:
    """Camera response: exposure, white balance, vignetting, gamma, blur, noise, JPEG. Returns uint8 BGR.

    ``hard_rng`` (hard pairs): a wider exposure range, more and directional blur, lower contrast, lower JPEG
    quality, drawn from that generator after the default draws.
    """
    h, w, _ = radiance.shape
    exposure = rng.uniform(0.7, 1.3) * rng.uniform(1.0, 1.15, 3)
    if hard_rng is not None:
        exposure = exposure * hard_rng.uniform(0.5, 2.0)
    yy, xx = np.ogrid[0:h, 0:w]
    r2 = (((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / (w * w / 4 + h * h / 4)).astype(np.float32)
    # NaN can come from the rare degenerate triangle normal of Open3D's primitives: render such pixels black.
    image = np.nan_to_num(radiance, nan=0.0) * exposure * (1 - rng.uniform(0, 0.35) * r2)[..., None]
    image = np.clip(image, 0, 1) ** (1 / rng.uniform(1.8, 2.4)) * 255
    blur = min(rng.uniform(0.3, 0.9) + rng.exponential(0.15), 1.6)  # optics, focus and a little motion
    image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), blur)
    noise = rng.uniform(1.0, 5.0)
    quality = int(rng.integers(70, 96))
    if hard_rng is not None:
        if hard_rng.random() < 0.5:  # motion blur: a line kernel of 3-15 px in a random direction
            length = int(hard_rng.integers(3, 16))
            kernel = np.zeros((length, length), np.float32)
            kernel[length // 2] = 1.0 / length
            rotation = cv2.getRotationMatrix2D(((length - 1) / 2, (length - 1) / 2), hard_rng.uniform(0, 180), 1)
            kernel = cv2.warpAffine(kernel, rotation, (length, length))
            image = cv2.filter2D(image, -1, kernel / max(kernel.sum(), 1e-6))
        else:
            image = cv2.GaussianBlur(image, (0, 0), hard_rng.uniform(0.3, 2.0))
        mean = image.mean()
        image = mean + (image - mean) * hard_rng.uniform(0.35, 1.0)  # low contrast: less texture for SIFT
        quality = int(hard_rng.integers(30, 91))
    image += rng.standard_normal(image.shape, dtype=np.float32) * noise
    image = np.clip(image, 0, 255).astype(np.uint8)[..., ::-1]
    _ok, encoded = cv2.imencode(".jpg", np.ascontiguousarray(image), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(encoded, cv2.IMREAD_COLOR)


@dataclass(frozen=True)
class RenderedPair:
    """Two rendered views of one scene with exact geometry.

    Attributes:
        image1, image2: uint8 BGR images [H1, W1, 3], [H2, W2, 3].
        depth1, depth2: float64 [H, W] z-depth in metres (inf on the sky).
        camera1, camera2: the cameras (K, size, world pose).
        R, t: relative pose, ``x_cam2 = R @ x_cam1 + t``; ``t`` unit norm.
        kind: scene kind (``landmark``, ``street``, ``indoor``, ``objects``).
        seed: the seed that reproduces this pair; covisible: fraction of pixels seen by both cameras.
        appearance: amplitude of the per-view texture change (0: identical surfaces in both views).
    """

    image1: np.ndarray
    image2: np.ndarray
    depth1: np.ndarray
    depth2: np.ndarray
    camera1: Camera
    camera2: Camera
    R: np.ndarray
    t: np.ndarray
    kind: str
    seed: int
    covisible: float
    appearance: float = 0.0


def _transients(scene: _Scene, camera: Camera, raycaster, rng, count=None) -> tuple[list, list]:
    """Objects standing on the ground between a camera and the scene (people, cars, bags, bushes)."""
    meshes, materials = [], []
    ray = _cast(raycaster, camera, 4 * _LOWRES)
    ground = np.flatnonzero(np.isfinite(ray["depth"]) & (ray["depth"] > 2.0 * scene.transient_scale))
    for _ in range(rng.integers(*(count or scene.transients)) if len(ground) else 0):
        i = rng.choice(ground)
        point = camera.center + ray["depth"][i] * rng.uniform(0.35, 0.9) * ray["directions"][i]
        base = np.array([point[0], point[1], scene.ground(point[0], point[1])])
        size = scene.transient_scale * rng.uniform(0.3, 1.0)
        shape = rng.integers(3)
        if shape == 0:  # a person or a post
            mesh = _cylinder(size * 0.15, size, base)
        elif shape == 1:  # a car, a crate
            dims = size * rng.uniform([0.5, 0.3, 0.4], [2.5, 1.0, 0.9])
            mesh = _box(dims, base + [0, 0, dims[2] / 2], rng.uniform(0, 180))
        else:  # a bush, a ball
            mesh = _sphere(size * 0.3, base + [0, 0, size * 0.3])
        meshes.append(mesh)
        materials.append(dict(_random_material(rng, 0.01 * scene.transient_scale), anchor=base.astype(np.float32),
                              rotation=np.eye(3, dtype=np.float32)))
    return meshes, materials


def _harden(poses, hard_rng):
    """Hard pairs: camera 2 farther from camera 1 (up to 1.8x), rolled by up to 60 and turned by up to 15 degrees."""
    (center1, rotation1), (center2, rotation2) = poses
    center2 = center1 + (center2 - center1) * hard_rng.uniform(1.0, 1.8)
    rotation2 = _rotate_camera(rotation2, hard_rng.uniform(-15, 15), hard_rng.uniform(-8, 8), hard_rng.uniform(-60, 60))
    return [(center1, rotation1), (center2, rotation2)]


def _draw_cameras(scene: _Scene, raycaster, camera_sampler, rng, max_tries: int = 60, hard_rng=None):
    same_camera = scene.outdoor is False and rng.random() < 0.7
    fov = HARD_FOV_DEG if hard_rng is not None else (35.0, 80.0)
    for _ in range(max_tries):
        poses = camera_sampler(rng)
        if hard_rng is not None:
            poses = _harden(poses, hard_rng)
        if not all(scene.free(center) for center, _ in poses):
            continue
        intrinsics = [_sample_intrinsics(rng, fov)]
        intrinsics.append(intrinsics[0] if same_camera else _sample_intrinsics(rng, fov))
        cameras = [Camera(K, w, h, R_cw, center) for (center, R_cw), (K, w, h) in zip(poses, intrinsics, strict=False)]
        rays = [_cast(raycaster, camera, _LOWRES) for camera in cameras]
        if any(np.isfinite(ray["depth"]).mean() < 0.5 or np.median(ray["depth"]) < 0.5 for ray in rays):
            continue
        if any(np.mean(np.sum(ray["normals"] * ray["directions"], 1) > 0) > 0.02 for ray in rays):
            continue  # a camera inside a solid sees back faces
        covisible = min(_covisible_fraction(rays[0], cameras[0], rays[1], cameras[1], _LOWRES),
                        _covisible_fraction(rays[1], cameras[1], rays[0], cameras[0], _LOWRES))
        if covisible >= MIN_COVISIBLE:
            return cameras, covisible
    return None


def render_pair(seed: int, *, bank: int = 0, kind: str | None = None, hard: bool = False) -> RenderedPair:
    """Renders one calibrated image pair; a pure function of its arguments.

    Args:
        seed: pair seed (any non-negative integer).
        bank: texture volume index (train 0, test 1) so that test textures are unseen.
        kind: scene kind, or None to draw one with probabilities ``SCENE_WEIGHTS``.
        hard: widen the pair toward hard real pairs (module docstring); its draws come from a generator of its
            own, so ``hard=False`` pairs are the same as before it existed.

    Returns:
        RenderedPair whose cameras see at least ``MIN_COVISIBLE`` of each other's image.
    """
    if kind is not None and kind not in SCENE_KINDS:
        raise ValueError(f"kind must be one of {SCENE_KINDS}, got {kind!r}")
    rng = np.random.default_rng([DEFAULT_BASE_SEED, 11, seed])
    hard_rng = np.random.default_rng([DEFAULT_BASE_SEED, 12, seed]) if hard else None
    kind = kind or str(rng.choice(SCENE_KINDS, p=SCENE_WEIGHTS))
    while True:
        scene, camera_sampler = _SCENE_BUILDERS[kind](rng)
        raycaster = scene.raycasting_scene()
        drawn = _draw_cameras(scene, raycaster, camera_sampler, rng, hard_rng=hard_rng)
        if drawn is not None:
            break
    (camera1, camera2), covisible = drawn
    volume = _texture_volume(bank)
    images, depths, lighting = [], [], None
    # Objects in both views that moved in between (cars, people): confident matches off the epipolar geometry.
    movers = _transients(scene, camera1, raycaster, rng, scene.movers)
    moves = [(rng.normal(0, 30), rng.normal(0, 1.0, 2) * scene.transient_scale) for _ in movers[0]]
    for index, camera in enumerate((camera1, camera2)):
        # Objects seen in this view only (people, cars, bags) and this view's illumination.
        meshes, materials = _transients(scene, camera, raycaster, rng)
        for mesh, material, (yaw, shift) in zip(*movers, moves, strict=False):
            if index == 1:  # rigidly moved about its anchor, the texture going along
                anchor = material["anchor"].astype(np.float64)
                mesh = o3d.geometry.TriangleMesh(mesh).rotate(_yaw_matrix(yaw), center=anchor).translate([*shift, 0])
                material = dict(material, anchor=(anchor + [*shift, 0]).astype(np.float32),
                                rotation=_yaw_matrix(yaw).astype(np.float32))
            meshes.append(mesh)
            materials.append(material)
        view = _Scene(scene.meshes, scene.materials + materials, scene.outdoor, scene.light, scene.lamp)
        view_raycaster = scene.raycasting_scene(meshes)
        lighting = _lighting(scene, rng, lighting)
        ray = _cast(view_raycaster, camera)
        images.append(_develop(_shade(view, view_raycaster, camera, ray, volume, lighting), rng, hard_rng))
        depths.append(ray["depth"].reshape(ray["shape"]))
    R, t = relative_pose(camera1, camera2)
    return RenderedPair(images[0], images[1], depths[0], depths[1], camera1, camera2, R, t / np.linalg.norm(t),
                        kind, int(seed), covisible, float(lighting.appearance))


# -------------------------------------------------------------------------------------------------- matches
@dataclass(frozen=True)
class EssentialPair:
    """Putative matches of one calibrated image pair with ground truth; row i of each [N, ...] array is a match.

    Attributes:
        name: pair id (``train_00012``, or the real pair's folder name).
        kind: scene kind or dataset group.
        points1, points2: float64 [N, 2] pixel coordinates (raw, possibly distorted images).
        x1, x2: float64 [N, 2] normalized coordinates (undistorted, ``K^-1`` applied).
        labels: bool [N], ground-truth inlier: squared symmetric epipolar distance < 1e-4.
        epipolar_distance: float64 [N] that distance under ``E = [t]_x R``.
        K1, K2: float64 [3, 3] intrinsics; dist1, dist2: OpenCV distortion coefficients or None.
        R, t: ground-truth relative pose, ``x_cam2 = R @ x_cam1 + t``, ``t`` unit norm.
        image_size1, image_size2: ``(width, height)`` in pixels.
        ratios: float32 [N] ratio-test values, or None.
        distances: float32 [N] SIFT descriptor distances, or None (files written before they were stored).
        mutual: bool [N] whether the match is a mutual nearest neighbour, or None (likewise).
        reprojection_error: float32 [N] pixel distance of points2 from the true image of points1 (rendered depth;
            inf where point 1 is on the sky or occluded in view 2), or None for real pairs.
        image1, image2: uint8 BGR images when kept (real pairs, figures), else None.
        seed: seed that reproduces a synthetic pair with ``render_pair``; gt_suspect: the real pair's flag.
    """

    name: str
    kind: str
    points1: np.ndarray
    points2: np.ndarray
    x1: np.ndarray
    x2: np.ndarray
    labels: np.ndarray
    epipolar_distance: np.ndarray
    K1: np.ndarray
    K2: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image_size1: tuple[int, int]
    image_size2: tuple[int, int]
    dist1: np.ndarray | None = None
    dist2: np.ndarray | None = None
    ratios: np.ndarray | None = None
    reprojection_error: np.ndarray | None = None
    image1: np.ndarray | None = None
    image2: np.ndarray | None = None
    seed: int | None = None
    gt_suspect: bool = False
    distances: np.ndarray | None = None
    mutual: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.x1)

    @property
    def inlier_ratio(self) -> float:
        return float(self.labels.mean()) if len(self.labels) else 0.0


def _reprojection_error(rendered: RenderedPair, points1: np.ndarray, points2: np.ndarray) -> np.ndarray:
    camera1, camera2 = rendered.camera1, rendered.camera2
    col = np.clip(np.round(points1[:, 0]).astype(int), 0, camera1.width - 1)
    row = np.clip(np.round(points1[:, 1]).astype(int), 0, camera1.height - 1)
    depth = rendered.depth1[row, col]
    rays = np.concatenate([points1, np.ones((len(points1), 1))], 1) @ np.linalg.inv(camera1.K).T
    world = camera1.center + (np.where(np.isfinite(depth), depth, 0)[:, None] * rays) @ camera1.R_cw
    cam = world @ camera2.R_cw.T + camera2.t_cw
    with np.errstate(divide="ignore", invalid="ignore"):
        projected = cam @ camera2.K.T
        uv = projected[:, :2] / projected[:, 2:3]
    error = np.linalg.norm(uv - points2, axis=1)
    inside = (cam[:, 2] > 0) & (uv[:, 0] > -0.5) & (uv[:, 0] < camera2.width - 0.5) & (uv[:, 1] > -0.5) & (
        uv[:, 1] < camera2.height - 0.5)
    c2 = np.clip(np.round(np.nan_to_num(uv[:, 0])).astype(int), 0, camera2.width - 1)
    r2 = np.clip(np.round(np.nan_to_num(uv[:, 1])).astype(int), 0, camera2.height - 1)
    visible = inside & np.isfinite(depth) & (rendered.depth2[r2, c2] > cam[:, 2] * 0.97 - 0.05)
    return np.where(visible, error, np.inf).astype(np.float32)


def make_match_pair(
    rendered: RenderedPair,
    *,
    name: str | None = None,
    max_features: int = DEFAULT_MAX_FEATURES,
    ratio: float = DEFAULT_RATIO,
    mutual: bool = False,
    keep_images: bool = False,
    matcher: str | None = None,
    contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
    rootsift: bool = False,
) -> EssentialPair:
    """SIFT matches of a rendered pair, normalized and labelled by the epipolar ground truth.

    Args:
        rendered: output of ``render_pair``.
        name: pair id (default ``seed_<seed>``).
        max_features: SIFT keypoints per image.
        ratio: Lowe's ratio threshold.
        mutual: keep only mutual nearest neighbours.
        keep_images: store the images in the result (for figures).
        matcher: a named regime of ``hdcore.geometry.matching.MATCHERS`` (overrides ``mutual``; ``ratio`` is
            its threshold); None: the ratio test at ``ratio``.
        contrast_threshold: SIFT's contrast threshold.
        rootsift: RootSIFT descriptors (``detect_sift``).

    Returns:
        EssentialPair; ``labels`` = squared symmetric epipolar distance (seed paper, Eq. 3) < 1e-4.
    """
    options = matcher_options(matcher, ratio) if matcher else {"ratio": ratio, "mutual": mutual}
    matches = match_sift(rendered.image1, rendered.image2, max_features, contrast_threshold=contrast_threshold,
                         rootsift=rootsift, **options)
    K1, K2 = rendered.camera1.K, rendered.camera2.K
    x1 = normalize_points(matches.points1, K1, name="points1", k_name="K1")
    x2 = normalize_points(matches.points2, K2, name="points2", k_name="K2")
    distance = symmetric_epipolar_distance(x1, x2, essential_from_pose(rendered.R, rendered.t))
    return EssentialPair(
        name=name or f"seed_{rendered.seed}", kind=rendered.kind, points1=matches.points1, points2=matches.points2,
        x1=x1, x2=x2, labels=distance < GT_INLIER_THRESHOLD, epipolar_distance=distance, K1=K1, K2=K2,
        R=rendered.R, t=rendered.t, image_size1=(rendered.camera1.width, rendered.camera1.height),
        image_size2=(rendered.camera2.width, rendered.camera2.height), ratios=matches.ratios,
        reprojection_error=_reprojection_error(rendered, matches.points1, matches.points2),
        image1=rendered.image1 if keep_images else None, image2=rendered.image2 if keep_images else None,
        seed=rendered.seed, distances=matches.distances, mutual=matches.mutual,
    )


# ------------------------------------------------------------------------------------------ splits and files
def _pair_seed(split: str, index: int, attempt: int, base_seed: int) -> int:
    """Disjoint seed streams per split: train and test never share a scene."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    sequence = np.random.SeedSequence([base_seed, SPLITS[split], index, attempt])
    return int(sequence.generate_state(1, np.uint64)[0] >> np.uint64(1))


def generate_pairs(
    split: str,
    num_pairs: int,
    *,
    base_seed: int = DEFAULT_BASE_SEED,
    start: int = 0,
    max_features: int = DEFAULT_MAX_FEATURES,
    ratio: float = DEFAULT_RATIO,
    progress: bool = False,
    matcher: str | None = None,
    contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
    hard_fraction: float = 0.0,
) -> list[EssentialPair]:
    """Renders and matches ``num_pairs`` pairs of a split; deterministic in its arguments.

    Pair ``i`` is drawn from seed stream (base_seed, split, i); a draw with fewer than ``MIN_MATCHES`` matches or
    ``MIN_GT_INLIERS`` ground-truth inliers is replaced by the next attempt of the same stream.

    Args:
        split: ``"train"`` or ``"test"`` (disjoint seeds and texture volumes).
        num_pairs: number of pairs, >= 0.
        base_seed: root seed.
        start: index of the first pair (to generate a split in chunks).
        max_features, ratio: SIFT budget and ratio-test threshold.
        progress: show a tqdm bar.
        matcher, contrast_threshold: as in ``make_match_pair``.
        hard_fraction: fraction of the pairs rendered with ``hard=True``, in [0, 1] (which ones is a pure
            function of the pair's index, so chunks agree with one long run).

    Returns:
        list of EssentialPair named ``<split>_<index:05d>``.
    """
    if int(num_pairs) != num_pairs or num_pairs < 0:
        raise ValueError(f"num_pairs must be a non-negative integer, got {num_pairs}")
    if not 0.0 <= hard_fraction <= 1.0:
        raise ValueError(f"hard_fraction must be in [0, 1], got {hard_fraction}")
    pairs = []
    for index in tqdm(range(start, start + num_pairs), desc=f"essential {split}", disable=not progress):
        # Low-discrepancy choice of the hard pairs: index i is hard when floor((i+1) f) > floor(i f).
        hard = np.floor((index + 1) * hard_fraction) > np.floor(index * hard_fraction)
        for attempt in range(1000):
            rendered = render_pair(_pair_seed(split, index, attempt, base_seed), bank=SPLITS[split], hard=bool(hard))
            pair = make_match_pair(rendered, name=f"{split}_{index:05d}", max_features=max_features, ratio=ratio,
                                   matcher=matcher, contrast_threshold=contrast_threshold)
            if len(pair) >= MIN_MATCHES and pair.labels.sum() >= MIN_GT_INLIERS:
                break
        pairs.append(pair)
    return pairs


_PER_MATCH = ("points1", "points2", "x1", "x2", "labels", "epipolar_distance", "ratios", "reprojection_error")
_OPTIONAL_PER_MATCH = ("distances", "mutual")  # stored when every pair has them


def save_pairs(pairs: list[EssentialPair], path, *, config: dict | None = None) -> Path:
    """Writes pairs to one ``.npz``: per-match arrays concatenated, with ``offsets`` [P + 1] delimiting pairs.

    Keys: ``x1``, ``x2`` float64 [M, 2] (normalized), ``points1``, ``points2`` float64 [M, 2] (pixels), ``labels``
    bool [M], ``epipolar_distance`` float64 [M], ``ratios`` float32 [M], ``reprojection_error`` float32 [M] (inf:
    no true point), ``distances`` float32 [M] and ``mutual`` bool [M] when every pair has them, ``offsets`` int64 [P + 1], ``K1``, ``K2``, ``R`` float64 [P, 3, 3], ``t`` float64 [P, 3] (unit),
    ``image_size1``, ``image_size2`` int64 [P, 2] (width, height), ``pair_ids``, ``kinds`` (str [P]), ``seeds``
    int64 [P], ``format_version``, ``config`` (JSON). Images are not stored (``render_pair(seed)`` remakes them).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lengths = np.array([len(p) for p in pairs], dtype=np.int64)
    arrays = {"offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)}
    for key in _PER_MATCH:
        values = [getattr(p, key) if getattr(p, key) is not None else np.full(len(p), np.nan) for p in pairs]
        arrays[key] = np.concatenate(values) if values else np.zeros(0)
    for key in _OPTIONAL_PER_MATCH:
        if pairs and all(getattr(p, key) is not None for p in pairs):
            arrays[key] = np.concatenate([getattr(p, key) for p in pairs])
    for key in ("K1", "K2", "R", "t"):
        arrays[key] = np.array([getattr(p, key) for p in pairs], dtype=np.float64)
    arrays["image_size1"] = np.array([p.image_size1 for p in pairs], dtype=np.int64).reshape(-1, 2)
    arrays["image_size2"] = np.array([p.image_size2 for p in pairs], dtype=np.int64).reshape(-1, 2)
    arrays["pair_ids"] = np.array([p.name for p in pairs], dtype=str)
    arrays["kinds"] = np.array([p.kind for p in pairs], dtype=str)
    arrays["seeds"] = np.array([-1 if p.seed is None else p.seed for p in pairs], dtype=np.int64)
    arrays["format_version"] = np.array(FORMAT_VERSION)
    arrays["config"] = np.array(json.dumps(config or {}))
    np.savez_compressed(path, **arrays)
    return path


def load_pairs(path) -> list[EssentialPair]:
    """Reads a file written by ``save_pairs`` (no pickle) back into EssentialPair objects."""
    with np.load(Path(path), allow_pickle=False) as data:
        if int(data["format_version"]) != FORMAT_VERSION:
            raise ValueError(f"path: format version {int(data['format_version'])}, expected {FORMAT_VERSION}")
        arrays = {key: data[key] for key in data.files}
    offsets = arrays["offsets"]
    pairs = []
    for i, name in enumerate(arrays["pair_ids"]):
        rows = slice(offsets[i], offsets[i + 1])
        per_match = {key: arrays[key][rows] for key in _PER_MATCH}
        per_match.update({key: arrays[key][rows] for key in _OPTIONAL_PER_MATCH if key in arrays})
        pairs.append(EssentialPair(
            name=str(name), kind=str(arrays["kinds"][i]), **per_match, K1=arrays["K1"][i], K2=arrays["K2"][i],
            R=arrays["R"][i], t=arrays["t"][i], image_size1=tuple(int(v) for v in arrays["image_size1"][i]),
            image_size2=tuple(int(v) for v in arrays["image_size2"][i]),
            seed=None if arrays["seeds"][i] < 0 else int(arrays["seeds"][i])))
    return pairs


def load_real_pairs(
    root=REAL_ROOT,
    *,
    max_features: int = DEFAULT_MAX_FEATURES,
    ratio: float = DEFAULT_RATIO,
    mutual: bool = False,
    keep_images: bool = True,
    matcher: str | None = None,
    contrast_threshold: float = DEFAULT_CONTRAST_THRESHOLD,
    rootsift: bool = False,
) -> list[EssentialPair]:
    """SIFT matches (ratio test by default) of the developer real pairs (``<root>/pairs2d/*/``, format of its README).

    Points are undistorted with each pair's ``dist1`` / ``dist2`` before normalization; labels use the README's
    squared symmetric epipolar distance < 1e-4 under ``E = [t]_x R``. Evaluation only: never train on these.

    Args:
        root: folder holding ``pairs2d/`` (default ``../shared/data/real`` next to the repository).
        max_features, ratio, mutual: matching parameters.
        keep_images: keep the images (for figures).
        matcher, contrast_threshold, rootsift: as in ``make_match_pair`` / ``match_sift``.

    Returns:
        EssentialPair per pair folder, sorted by name; ``kind`` is the pair's ``group``.
    """
    folder = Path(root) / "pairs2d"
    if not folder.is_dir():
        raise ValueError(f"root: {folder} is not a directory")
    pairs = []
    for directory in sorted(p for p in folder.iterdir() if (p / "meta.json").is_file()):
        meta = json.loads((directory / "meta.json").read_text())
        image1 = cv2.imread(str(directory / "image1.png"), cv2.IMREAD_COLOR)
        image2 = cv2.imread(str(directory / "image2.png"), cv2.IMREAD_COLOR)
        if image1 is None or image2 is None:
            raise ValueError(f"root: cannot read the images of {directory}")
        K1, K2 = np.array(meta["K1"], float), np.array(meta["K2"], float)
        dist1 = None if meta.get("dist1") is None else np.array(meta["dist1"], float)
        dist2 = None if meta.get("dist2") is None else np.array(meta["dist2"], float)
        R, t = np.array(meta["R"], float), np.array(meta["t"], float)
        t = t / np.linalg.norm(t)
        options = matcher_options(matcher, ratio) if matcher else {"ratio": ratio, "mutual": mutual}
        matches = match_sift(image1, image2, max_features, contrast_threshold=contrast_threshold, rootsift=rootsift,
                             **options)
        x1 = normalize_points(matches.points1, K1, dist1, name="points1", k_name="K1")
        x2 = normalize_points(matches.points2, K2, dist2, name="points2", k_name="K2")
        distance = symmetric_epipolar_distance(x1, x2, essential_from_pose(R, t))
        pairs.append(EssentialPair(
            name=meta["name"], kind=meta.get("group", "real"), points1=matches.points1, points2=matches.points2,
            x1=x1, x2=x2, labels=distance < GT_INLIER_THRESHOLD, epipolar_distance=distance, K1=K1, K2=K2, R=R, t=t,
            image_size1=(image1.shape[1], image1.shape[0]), image_size2=(image2.shape[1], image2.shape[0]),
            dist1=dist1, dist2=dist2, ratios=matches.ratios, image1=image1 if keep_images else None,
            image2=image2 if keep_images else None, gt_suspect=bool(meta.get("gt_suspect", False)),
            distances=matches.distances, mutual=matches.mutual))
    return pairs


def summarize(pairs: list[EssentialPair]) -> dict:
    """Match counts and ground-truth inlier ratios: quantiles (5, 25, 50, 75, 95 %) and means, per kind too."""
    def stats(group):
        counts = np.array([len(p) for p in group])
        ratios = np.array([p.inlier_ratio for p in group])
        q = [5, 25, 50, 75, 95]
        return {"pairs": len(group), "matches_mean": float(counts.mean()),
                "matches_quantiles": dict(zip(q, np.percentile(counts, q).round(1).tolist(), strict=False)),
                "inlier_ratio_mean": float(ratios.mean()),
                "inlier_ratio_quantiles": dict(zip(q, np.percentile(ratios, q).round(3).tolist(), strict=False))}

    summary = {"all": stats(pairs)} if pairs else {}
    for kind in sorted({p.kind for p in pairs}):
        summary[kind] = stats([p for p in pairs if p.kind == kind])
    return summary


def save_example_figure(path, seeds=(0, 1), *, bank: int = 0, max_lines: int = 150) -> Path:
    """Draws rendered pairs side by side with a sample of their matches: green GT inliers, red outliers.

    Args:
        path: PNG to write.
        seeds: ``render_pair`` seeds, one row each.
        bank: texture volume (0 train, 1 test).
        max_lines: matches drawn per pair (a random sample, seeded).

    Returns:
        The path written.
    """
    rows = []
    for seed in seeds:
        rendered = render_pair(int(seed), bank=bank)
        pair = make_match_pair(rendered)
        height = max(rendered.image1.shape[0], rendered.image2.shape[0])
        width1 = rendered.image1.shape[1]
        canvas = np.zeros((height + 26, width1 + rendered.image2.shape[1], 3), np.uint8)
        canvas[26:26 + rendered.image1.shape[0], :width1] = rendered.image1
        canvas[26:26 + rendered.image2.shape[0], width1:] = rendered.image2
        chosen = np.random.default_rng(seed).permutation(len(pair))[:max_lines]
        for k in chosen:
            a = tuple(int(v) for v in np.round(pair.points1[k] + [0, 26]))
            b = tuple(int(v) for v in np.round(pair.points2[k] + [width1, 26]))
            cv2.line(canvas, a, b, (0, 200, 0) if pair.labels[k] else (0, 0, 230), 1, cv2.LINE_AA)
        rotation = np.degrees(np.arccos(np.clip((np.trace(rendered.R) - 1) / 2, -1, 1)))
        title = (f"{rendered.kind}, seed {seed}: {len(pair)} matches, {pair.inlier_ratio:.0%} GT inliers, "
                 f"rotation {rotation:.0f} deg")
        cv2.putText(canvas, title, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(canvas)
    width = max(r.shape[1] for r in rows)
    rows = [cv2.copyMakeBorder(r, 0, 4, 0, width - r.shape[1], cv2.BORDER_CONSTANT) for r in rows]
    picture = np.concatenate(rows, axis=0)
    if picture.shape[1] > 1000:  # keep the committed PNG small
        picture = cv2.resize(picture, None, fx=1000 / picture.shape[1], fy=1000 / picture.shape[1],
                             interpolation=cv2.INTER_AREA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), picture, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return path


def main(argv: list[str] | None = None) -> int:
    """``python -m hdcore.data.essential --split train|test --pairs N --out DIR``: writes ``DIR/<split>.npz``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=sorted(SPLITS), required=True)
    parser.add_argument("--pairs", type=int, required=True, help="number of pairs")
    parser.add_argument("--out", type=Path, default=Path("data_cache/essential"), help="output folder")
    parser.add_argument("--seed", type=int, default=DEFAULT_BASE_SEED, help="root seed")
    parser.add_argument("--start", type=int, default=0, help="index of the first pair (chunked generation)")
    parser.add_argument("--max-features", type=int, default=DEFAULT_MAX_FEATURES)
    parser.add_argument("--ratio", type=float, default=DEFAULT_RATIO)
    parser.add_argument("--matcher", default=None, help="matching regime (hdcore.geometry.matching.MATCHERS); "
                        "default: the ratio test at --ratio")
    parser.add_argument("--contrast-threshold", type=float, default=DEFAULT_CONTRAST_THRESHOLD)
    parser.add_argument("--hard-fraction", type=float, default=0.0, help="fraction of hard pairs, in [0, 1]")
    parser.add_argument("--threads", type=int, default=1, help="CPU threads for torch / OpenCV")
    args = parser.parse_args(argv)
    if args.pairs < 1:
        parser.error("--pairs must be >= 1")
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    started = time.perf_counter()
    pairs = generate_pairs(args.split, args.pairs, base_seed=args.seed, start=args.start,
                           max_features=args.max_features, ratio=args.ratio, progress=True, matcher=args.matcher,
                           contrast_threshold=args.contrast_threshold, hard_fraction=args.hard_fraction)
    seconds = time.perf_counter() - started
    name = args.split if args.start == 0 else f"{args.split}_{args.start:05d}"
    config = {"split": args.split, "pairs": args.pairs, "seed": args.seed, "start": args.start,
              "max_features": args.max_features, "ratio": args.ratio, "matcher": args.matcher,
              "contrast_threshold": args.contrast_threshold, "hard_fraction": args.hard_fraction, "seconds": round(seconds, 1),
              "command": "python -m hdcore.data.essential " + " ".join(sys.argv[1:] if argv is None else argv)}
    path = save_pairs(pairs, args.out / f"{name}.npz", config=config)
    summary = summarize(pairs)
    (args.out / f"{name}_summary.json").write_text(json.dumps({**config, "summary": summary}, indent=1))
    print(f"wrote {path} ({len(pairs)} pairs, {seconds:.0f} s)")
    print(json.dumps(summary["all"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
