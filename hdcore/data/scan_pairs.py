"""Seeded synthetic scan pairs for 3D registration: two scans of one procedural scene with their ground truth.

No 3DMatch download is possible here, so pairs are rendered from procedural scenes (``hdcore.data.rooms``):

- rooms: a furnished room shell; voxel 0.05 m, success at 0.30 m;
- objects: a single object (primitive compositions or scaled-down furniture) or a small table-top, about
  0.2-0.5 m across; voxel = 1/40 of the target's bounding-box diagonal, success at 10 % of it (the
  conventions of ``../shared/data/real/README.md``).

A scan is a short sweep of 1-3 depth frames of the virtual RGB-D camera of ``hdcore.data.scans`` with the noise of
``hdcore.data.noise``, fused in its first camera's frame. The second scan is rejection-sampled until the overlap
(``hdcore.data.labels.overlap_fraction`` of the downsampled scans under the ground truth) lies in [0.3, 0.9]; then
a uniformly random rigid motion is applied to the source so that the ground truth is arbitrary. Room scans live in
their first camera's frame (as 3DMatch fragments); object scans in an object-centred frame (as turntable scans
such as the bunny's).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from hdcore.data.labels import overlap_fraction
from hdcore.data.meshes import Mesh
from hdcore.data.rooms import furnished_room, random_object, tabletop
from hdcore.data.scans import (
    DEFAULT_SCAN_CONFIG,
    ScanConfig,
    draw_sensor,
    fuse_scan,
    look_at_transform,
    sweep_poses,
)
from hdcore.geometry.features import voxel_downsample
from hdcore.geometry.rigid import apply_transform, invert_transform, make_transform, random_rotation
from hdcore.tasks import RRE_MAX_DEG

__all__ = [
    "MAX_SCENES",
    "OBJECT_RTE_FRACTION",
    "OBJECT_VOXEL_FRACTION",
    "ROOM_RTE_MAX",
    "ROOM_VOXEL",
    "ScanPair",
    "generate_scan_pair",
]


logger = logging.getLogger(__name__)

ROOM_VOXEL = 0.05  # metres: the 3DMatch voxel size
ROOM_RTE_MAX = 0.30  # metres: the 3DMatch success threshold
OBJECT_VOXEL_FRACTION = 1 / 40  # of the target's axis-aligned bounding-box diagonal
OBJECT_RTE_FRACTION = 0.10  # of the target's bounding-box diagonal
MAX_SCENES = 20  # scenes tried per pair before giving up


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


def _room_pair(rng, config: ScanConfig):
    mesh, (W, D, H), occupied = furnished_room(rng)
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
        return look_at_transform(eye, aim) @ make_transform(roll, np.zeros(3))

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
        return draw_sensor(rng, config, config.room_near, far, noise, quantize)
    for _ in range(config.max_attempts):
        eye = free_position()
        if eye is None:
            continue
        aim = aim_from(eye)
        T_source = camera(eye, aim)
        source = fuse_scan(scene, config, T_source, sweep_poses(rng, config, 1.0), sensor(), rng)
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
            target = fuse_scan(scene, config, T_target, sweep_poses(rng, config, 1.0), sensor(), rng)
            T = invert_transform(T_target) @ T_source
            target_down = voxel_downsample(target, ROOM_VOXEL)
            if not config.room_points[0] <= len(target_down) <= config.room_points[1]:
                continue
            overlap = overlap_fraction(source_down, target_down, T, ROOM_VOXEL)
            if config.overlap[0] <= overlap <= config.overlap[1]:
                return source, target, T, ROOM_VOXEL, ROOM_RTE_MAX, "room", overlap, config.room_translation
    return None


def _object_pair(rng, config: ScanConfig):
    kind = "tabletop" if rng.random() < 0.4 else "object"
    mesh = tabletop(rng) if kind == "tabletop" else random_object(rng)
    low, high = mesh.bounds()
    scale = rng.uniform(0.2, 0.5) / np.linalg.norm(high - low)  # bounding-box diagonal 0.2-0.5 m
    centre = (low + high) / 2
    scaled = Mesh()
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
        return look_at_transform(eye, aim), float(np.linalg.norm(aim - eye))

    def centred(points, depth):
        # Object scans are expressed in an object-centred frame (camera axes, origin at the aimed point on
        # the optical axis), like turntable / object scans (e.g. the Stanford bunny's): it keeps the
        # rotation-to-translation lever arm of the 10 %-of-diagonal success threshold object-sized.
        return points - np.array([0.0, 0.0, depth])

    def scan(T_world_camera):
        sweep = sweep_poses(rng, config, 0.1)  # drawn before the sensor, as the generator always has
        return fuse_scan(scene, config, T_world_camera, sweep, draw_sensor(rng, config, near, far, noise, quantize), rng)

    for _ in range(config.max_attempts):
        azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(0.1, 1.2)
        distance = diagonal * rng.uniform(1.3, 2.5)
        T_source, depth_source = camera(azimuth, elevation, distance)
        source = scan(T_source)
        if len(source) < 50:
            continue
        for _ in range(8):
            T_target, depth_target = camera(
                azimuth + rng.choice([-1, 1]) * rng.uniform(0.2, 2.0),
                np.clip(elevation + rng.normal(0, 0.3), 0.05, 1.4),
                distance * rng.uniform(0.8, 1.25),
            )
            target = scan(T_target)
            if len(target) < 50:
                continue
            voxel = float(np.linalg.norm(target.max(axis=0) - target.min(axis=0))) * OBJECT_VOXEL_FRACTION
            source_down, target_down = voxel_downsample(source, voxel), voxel_downsample(target, voxel)
            low, high = config.object_points
            if not (low <= len(source_down) <= high and low <= len(target_down) <= high):
                continue
            T = invert_transform(T_target) @ T_source
            overlap = overlap_fraction(source_down, target_down, T, voxel)
            if config.overlap[0] <= overlap <= config.overlap[1]:
                rte_max = voxel / OBJECT_VOXEL_FRACTION * OBJECT_RTE_FRACTION
                shift_source = make_transform(np.eye(3), (0.0, 0.0, -depth_source))
                shift_target = make_transform(np.eye(3), (0.0, 0.0, -depth_target))
                T = shift_target @ T @ invert_transform(shift_source)
                translation = config.object_translation * diagonal
                source, target = centred(source, depth_source), centred(target, depth_target)
                return source, target, T, voxel, rte_max, kind, overlap, translation
    return None


def generate_scan_pair(seed: int, kind: str | None = None, config: ScanConfig = DEFAULT_SCAN_CONFIG) -> ScanPair:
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
    for scene in range(MAX_SCENES):  # a scene without any valid pose pair is replaced by a fresh one
        result = make(rng, config)
        if result is not None:
            break
        logger.debug("seed %d: %s scene %d gave no pair with overlap in %s, building another", seed, kind, scene,
                     config.overlap)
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
