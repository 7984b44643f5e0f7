"""Scenes with known answers for the service tests (closed form, independent of the code under test).

* registration: random points, a random rigid ``T_target_source``, a fraction of targets replaced by outliers;
* essential: random 3D points seen by two pinhole cameras ``x_cam2 = R x_cam1 + t``, some matches replaced;
* subspace: DESIGN.md's synthetic line / plane samples (``hdcore.data.subspace``);
* images: a textured gray image SIFT finds features in (``textured_image``).

``benchmarks/soak.py`` builds its traffic from these too.
"""

from __future__ import annotations

import base64
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

K_TEST = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])


def encode(array: np.ndarray, dtype: str = "float64") -> dict:
    """DESIGN.md's encoded array: base64 of the C-order little-endian bytes."""
    values = np.ascontiguousarray(array, dtype="<f8" if dtype == "float64" else "<f4")
    return {"dtype": dtype, "shape": list(values.shape), "data": base64.b64encode(values.tobytes()).decode()}


def decode(value: dict) -> np.ndarray:
    """Inverse of :func:`encode`."""
    dtype = "<f8" if value["dtype"] == "float64" else "<f4"
    return np.frombuffer(base64.b64decode(value["data"]), dtype=dtype).reshape(value["shape"])


def rotation_error_deg(R: np.ndarray, R_gt: np.ndarray) -> float:
    """DESIGN.md: acos(clip((trace(R_gt^T R) - 1) / 2, -1, 1)) in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R_gt.T @ R) - 1) / 2, -1, 1))))


@dataclass(frozen=True)
class RegistrationScene:
    source: np.ndarray  # float64 [N, 3], metres
    target: np.ndarray  # float64 [N, 3], metres
    T: np.ndarray  # float64 [4, 4], T_target_source
    inlier: np.ndarray  # bool [N]


def registration_scene(seed: int, n: int = 500, outlier_ratio: float = 0.3, extent: float = 2.0,
                       noise: float = 0.002) -> RegistrationScene:
    """N correspondences in a cube of half-size ``extent`` metres; outliers: targets drawn uniformly."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.uniform(-0.5, 0.5, 3)
    source = rng.uniform(-extent, extent, (n, 3))
    target = source @ R.T + t + rng.normal(0, noise, (n, 3))
    outlier = rng.random(n) < outlier_ratio
    target[outlier] = rng.uniform(-extent, extent, (int(outlier.sum()), 3))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return RegistrationScene(source, target, T, ~outlier)


@dataclass(frozen=True)
class EssentialScene:
    points1: np.ndarray  # float64 [N, 2], pixels
    points2: np.ndarray  # float64 [N, 2], pixels
    K: np.ndarray  # float64 [3, 3]
    R: np.ndarray  # float64 [3, 3], x_cam2 = R x_cam1 + t
    t: np.ndarray  # float64 [3], unit norm
    E: np.ndarray  # float64 [3, 3], [t]_x R
    inlier: np.ndarray  # bool [N]


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def essential_scene(seed: int, n: int = 300, outlier_ratio: float = 0.1, noise_px: float = 0.0) -> EssentialScene:
    """Points 4-8 m in front of camera 1; camera 2 rotated by up to ~10 deg and moved ~0.5 m."""
    rng = np.random.default_rng(seed)
    R = Rotation.from_rotvec(rng.normal(0, 0.1, 3)).as_matrix()
    t = np.array([1.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)])
    t /= np.linalg.norm(t)
    X1 = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(4, 8, n)])
    X2 = X1 @ R.T + 0.5 * t
    def project(X):
        return (X[:, :2] / X[:, 2:3]) * K_TEST[0, 0] + K_TEST[:2, 2]
    points1 = project(X1) + rng.normal(0, noise_px, (n, 2))
    points2 = project(X2) + rng.normal(0, noise_px, (n, 2))
    outlier = rng.random(n) < outlier_ratio
    points2[outlier] = rng.uniform([0, 0], [640, 480], (int(outlier.sum()), 2))
    return EssentialScene(points1, points2, K_TEST.copy(), R, t, _skew(t) @ R, ~outlier)


def essential_error(E: np.ndarray, E_gt: np.ndarray) -> float:
    """Distance between two essential matrices up to scale and sign (both normalized to unit Frobenius norm)."""
    a, b = E / np.linalg.norm(E), E_gt / np.linalg.norm(E_gt)
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


def shape_cloud(seed: int, n: int = 4000) -> np.ndarray:
    """A 2 m object-scale cloud with structure FPFH can describe: sphere, box, cylinder and a floor patch."""
    rng = np.random.default_rng(seed)
    q = n // 4
    sphere = rng.normal(size=(q, 3))
    sphere = sphere / np.linalg.norm(sphere, axis=1, keepdims=True) * 0.3 + [0.5, 0.0, 0.0]
    box = rng.uniform(-1, 1, (q, 3))
    face = rng.integers(0, 3, q)
    box[np.arange(q), face] = np.sign(box[np.arange(q), face])
    box = box * [0.3, 0.2, 0.1] + [-0.4, 0.2, 0.0]
    angle, height = rng.uniform(0, 2 * np.pi, q), rng.uniform(-0.4, 0.4, q)
    cylinder = np.column_stack([0.15 * np.cos(angle), 0.15 * np.sin(angle), height]) + [0.0, -0.5, 0.0]
    floor = np.column_stack([rng.uniform(-1, 1, (q, 2)), np.full(q, -0.4)])
    return np.concatenate([sphere, box, cylinder, floor])


def textured_image(seed: int, size: tuple[int, int] = (240, 320)) -> np.ndarray:
    """uint8 [H, W] gray image: smooth noise plus 40 filled discs, rich in SIFT features."""

    rng = np.random.default_rng(seed)
    noise = cv2.resize(rng.integers(0, 256, (size[0] // 8, size[1] // 8), dtype=np.uint8), size[::-1],
                       interpolation=cv2.INTER_CUBIC)
    for _ in range(40):
        centre = (int(rng.integers(0, size[1])), int(rng.integers(0, size[0])))
        cv2.circle(noise, centre, int(rng.integers(3, 15)), int(rng.integers(0, 256)), -1)
    return noise
