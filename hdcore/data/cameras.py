"""Pinhole cameras of the image-pair renderer, and ray casting through their pixels.

Conventions (``../shared/DESIGN.md``): ``x_cam = R_cw @ x_world + t_cw``, pixels ``~ K @ x_cam`` with pixel centres
at integers and the origin at the top-left pixel; world frame z up, metres; camera frame x right, y down, z forward.
Relative pose of two cameras: ``x_cam2 = R @ x_cam1 + t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

__all__ = [
    "HARD_FOV_DEG",
    "LOWRES",
    "Camera",
    "cast_pixels",
    "covisible_fraction",
    "look_at",
    "relative_pose",
    "rotate_camera",
    "sample_intrinsics",
]


LOWRES = 8  # pixel step of the quick visibility check
_INVALID = o3d.t.geometry.RaycastingScene.INVALID_ID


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
        """float64 [3] world-to-camera translation ``-R_cw @ center`` (metres)."""
        return -self.R_cw @ self.center


def relative_pose(camera1: Camera, camera2: Camera) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` with ``x_cam2 = R @ x_cam1 + t`` (t in metres, not normalized)."""
    R = camera2.R_cw @ camera1.R_cw.T
    return R, camera2.t_cw - R @ camera1.t_cw


def look_at(center, target, roll_deg: float = 0.0) -> np.ndarray:
    """World-to-camera ``R_cw`` [3, 3] of a camera at ``center`` looking at ``target``, rolled by ``roll_deg``."""
    forward = np.asarray(target, float) - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-6 else np.array([1.0, 0.0, 0.0])
    down = np.cross(forward, right)
    R_cw = np.stack([right, down, forward])  # rows: camera axes in world coordinates
    c, s = np.cos(np.deg2rad(roll_deg)), np.sin(np.deg2rad(roll_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_cw


def rotate_camera(R_cw: np.ndarray, yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Rotates a camera about its own axes (yaw about y = down, pitch about x, roll about z)."""
    y, p, r = np.deg2rad([yaw_deg, pitch_deg, roll_deg])
    Ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    Rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return (Rz @ Rx @ Ry).T @ R_cw


HARD_FOV_DEG = (30.0, 95.0)  # horizontal field of view of the hard pairs


def sample_intrinsics(rng: np.random.Generator, fov_deg=(35.0, 80.0)) -> tuple[np.ndarray, int, int]:
    """``(K, width, height)``: width 480-800 px, aspect 4:3 / 3:2 / 16:9, horizontal FOV in ``fov_deg``."""
    width = int(rng.integers(60, 101)) * 8  # 480-800 px
    aspect = rng.choice([4 / 3, 3 / 2, 16 / 9], p=[0.5, 0.3, 0.2])
    height = round(width / aspect / 8) * 8
    focal = width / 2 / np.tan(np.deg2rad(rng.uniform(*fov_deg)) / 2)
    cx = (width - 1) / 2 + rng.uniform(-0.02, 0.02) * width
    cy = (height - 1) / 2 + rng.uniform(-0.02, 0.02) * height
    return np.array([[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]]), width, height


def cast_pixels(scene: o3d.t.geometry.RaycastingScene, camera: Camera, step: int = 1) -> dict:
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


def covisible_fraction(ray1: dict, camera1: Camera, ray2: dict, camera2: Camera, step: int) -> float:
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
