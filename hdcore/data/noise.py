"""Sensor noise models: the Kinect v1 depth camera of the scan pairs and the photo camera of the image pairs.

Depth (``hdcore.data.scans``): grazing-angle and random pixel dropout, elliptic holes, then the noise model of
Nguyen et al. (2012): axial sigma 1.2 mm + 1.9 mm (z - 0.4 m)^2 and lateral 0.8 px, both scaled by the pair's noise
scale, and optional Kinect v1 disparity quantization (1/8 px steps). Images (``hdcore.data.image_pairs``): the
camera response ``develop`` (exposure, white balance, vignetting, gamma, blur, Gaussian noise, JPEG).

Every function draws from the ``numpy.random.Generator`` it is given, in a fixed order, so that a seed reproduces
its output exactly.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["KINECT_DISPARITY_FB", "KINECT_SUBPIXEL", "develop", "dropout_mask", "kinect_depth_noise"]


KINECT_DISPARITY_FB = 580.0 * 0.075  # px * m: focal times baseline of the Kinect v1 depth camera
KINECT_SUBPIXEL = 8  # disparity is measured in 1/8 px steps


def dropout_mask(
    cosine: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    grazing: float,
    dropout: float,
    max_holes: int,
    width: int,
    height: int,
    rng: np.random.Generator,
) -> np.ndarray:
    """Which ray hits the depth sensor measures: bool [K].

    Args:
        cosine: float [K], |cos(incidence)| of each hit; below ``grazing`` is never measured, and oblique returns
            are weak (dropped with probability ``dropout + 0.5 (1 - cosine)^4``).
        u, v: float [K], pixel-centre offsets from the principal point (pixels) of each hit.
        grazing, dropout: as in ``hdcore.data.scans.Sensor``.
        max_holes: at most this many elliptic holes (dark or specular patches, 3-25 px radii) in a
            ``width`` x ``height`` image.
        rng: random source.
    """
    keep = cosine > grazing
    keep &= rng.random(len(cosine)) > dropout + 0.5 * (1 - cosine) ** 4  # oblique returns are weak
    for _ in range(rng.integers(0, max_holes + 1)):  # dark or specular patches
        cu, cv = (
            rng.uniform(-width / 2, width / 2),
            rng.uniform(-height / 2, height / 2),
        )
        ru, rv = rng.uniform(3, 25, 2)
        keep &= ((u - cu) / ru) ** 2 + ((v - cv) / rv) ** 2 > 1
    return keep


def kinect_depth_noise(
    depth: np.ndarray, rays: np.ndarray, noise_scale: float, quantize: bool, focal: float, rng: np.random.Generator
) -> np.ndarray:
    """Noisy camera-frame points float64 [K, 3] from exact depths (Nguyen et al. 2012, scaled by ``noise_scale``).

    Args:
        depth: float64 [K], exact z-depth in metres.
        rays: float [K, 3], camera-frame rays with z = 1 (so ``rays * depth`` are the exact points).
        noise_scale: multiplies the axial and lateral sigmas.
        quantize: measure disparity ``fb / z`` in 1/8 px steps (Kinect v1) after the axial noise.
        focal: focal length in pixels (lateral sigma 0.8 px).
        rng: random source.
    """
    # Kinect v1 (Nguyen et al. 2012): axial sigma grows with depth squared; lateral 0.8 px.
    axial = noise_scale * (0.0012 + 0.0019 * np.maximum(depth - 0.4, 0.0) ** 2)
    depth = depth + rng.normal(size=len(depth)) * axial
    if quantize:  # the sensor measures disparity fb / z in 1/8 px steps
        disparity = np.round(KINECT_DISPARITY_FB / depth * KINECT_SUBPIXEL) / KINECT_SUBPIXEL
        depth = KINECT_DISPARITY_FB / np.maximum(disparity, 1.0 / KINECT_SUBPIXEL)
    points = rays * depth[:, None]
    lateral = noise_scale * 0.8 * depth / focal
    points[:, :2] += rng.normal(size=(len(points), 2)) * lateral[:, None]
    return points


def develop(radiance: np.ndarray, rng, hard_rng=None) -> np.ndarray:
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
