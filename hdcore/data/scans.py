"""The virtual RGB-D camera of the 3D scan pairs: ray casting a depth frame and fusing a short sweep of frames.

A Kinect-like pinhole depth camera (62 degree field of view at the default 240 x 180 px, focal 196.875 px) casts one
ray per pixel centre into an Open3D ``RaycastingScene`` on the CPU; ``hdcore.data.noise`` turns the exact hits into
measurements (dropout, holes, Kinect v1 depth noise, disparity quantization). Camera frame: x right, y down,
z forward; ``T_world_camera`` [4, 4] maps camera to world coordinates (metres).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from hdcore.data.noise import dropout_mask, kinect_depth_noise
from hdcore.geometry.rigid import apply_transform, make_transform

__all__ = [
    "DEFAULT_SCAN_CONFIG",
    "ScanConfig",
    "Sensor",
    "draw_sensor",
    "fuse_scan",
    "look_at_transform",
    "pixel_rays",
    "render_depth",
    "sweep_poses",
]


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


DEFAULT_SCAN_CONFIG = ScanConfig()  # the generator's parameters (frozen, shared as a default)


def look_at_transform(eye, centre, up=(0.0, 0.0, 1.0)) -> np.ndarray:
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
class Sensor:
    """One scan's depth sensor: range limits ``near``, ``far`` (metres), noise scale, quantization, dropout."""

    near: float
    far: float
    noise_scale: float
    quantize: bool
    dropout: float
    grazing: float  # |cos(incidence)| below this is never measured


@lru_cache(maxsize=4)
def pixel_rays(width: int, height: int, focal: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel-centre offsets u, v [P] from the principal point and camera-frame rays [P, 3] with z = 1."""
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    u, v = u.ravel(), v.ravel()
    rays = np.stack([u / focal, v / focal, np.ones_like(u)], axis=1)
    for array in (u, v, rays):
        array.flags.writeable = False
    return u, v, rays


def render_depth(scene, config: ScanConfig, T_world_camera: np.ndarray, sensor: Sensor, rng) -> np.ndarray:
    """One noisy depth frame as float64 [K, 3] points in the camera frame."""
    u, v, directions = pixel_rays(config.width, config.height, config.focal)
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
    keep = dropout_mask(cosine, u[hit], v[hit], sensor.grazing, sensor.dropout, config.max_holes, config.width,
                        config.height, rng)
    return kinect_depth_noise(depth[keep], rays_hit[keep], sensor.noise_scale, sensor.quantize, config.focal, rng)


def fuse_scan(
    scene, config: ScanConfig, T_world_camera: np.ndarray, sweep: list[np.ndarray], sensor, rng
) -> np.ndarray:
    """Fuse frames at ``T_world_camera @ step`` for every step of the sweep into the first camera frame."""
    parts = []
    for step in sweep:
        points = render_depth(scene, config, T_world_camera @ step, sensor, rng)
        parts.append(apply_transform(step, points) if len(points) else points)
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def sweep_poses(rng, config: ScanConfig, scale: float) -> list[np.ndarray]:
    """Relative poses of the frames of one scan (a short hand-held pan), first is the identity."""
    count = int(rng.integers(config.frames[0], config.frames[1] + 1))
    steps, current = [np.eye(4)], np.eye(4)
    yaw_rate, pitch_rate = rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1)  # radians per frame
    for _ in range(count - 1):
        R = Rotation.from_euler("yx", [yaw_rate, pitch_rate]).as_matrix()  # camera y is down: pan
        current = current @ make_transform(R, rng.normal(0, 0.04 * scale, 3))
        steps.append(current)
    return steps


def draw_sensor(rng, config: ScanConfig, near: float, far: float, noise_scale: float, quantize: bool) -> Sensor:
    """A ``Sensor`` with the given range and noise, its dropout and grazing limit drawn from ``rng``."""
    return Sensor(
        near, far, noise_scale, quantize, rng.uniform(*config.pixel_dropout), rng.uniform(0.03, 0.15)
    )
