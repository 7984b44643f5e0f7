"""Seeded image sequences with known poses: one video camera orbiting a rendered scene (SfM test data).

The frames are rendered with the pieces of the pair renderer (:mod:`hdcore.data.image_pairs`: the same procedural
scenes, solid textures, shading and camera response; nothing is copied here): one scene, one lighting (a video, not a photo
collection), one pinhole camera ``K`` for every frame. The camera orbits the scene's centre at a slowly varying
distance and height; most steps are ``step_deg`` of azimuth, and every ``wide_every``-th step is ``wide_deg``
(a wide-baseline frame, the case where robust verification matters most).

``hdconv data sequence --out DIR [--frames 24] [--seed 0] [--width 640 --height 480]`` writes
``DIR/images/frame_000.png ...`` and ``DIR/cameras.json`` (see :func:`write_sequence`).

Conventions (``../shared/DESIGN.md``): ``x_cam = R_cw @ x_world + t_cw``; pixels ``~ K @ x_cam`` with the origin at
the top-left pixel's centre (COLMAP puts it at that pixel's top-left corner: its principal point is ``cx + 0.5``,
``cy + 0.5``; ``cameras.json`` gives both). World frame: z up, metres. Camera frame: x right, y down, z forward.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hdcore.data.cameras import Camera, cast_pixels, look_at
from hdcore.data.noise import develop
from hdcore.data.scene_kinds import objects_scene
from hdcore.data.shading import draw_lighting, shade
from hdcore.data.textures import DEFAULT_BASE_SEED, texture_volume

__all__ = ["RenderedSequence", "load_sequence", "orbit_cameras", "render_sequence", "write_sequence"]

SEQUENCE_KINDS = ("objects",)  # scenes with a centre to orbit (the pair renderer's "objects" builder)


@dataclass(frozen=True)
class RenderedSequence:
    """Frames of one scene with exact poses.

    Attributes:
        images: uint8 BGR images [H, W, 3], one per frame.
        cameras: the frames' cameras (shared ``K``, world pose of each frame).
        wide: bool [F]; ``wide[i]`` is True when frame i is a wide-baseline step (``wide_deg``) from frame i - 1.
        azimuth_deg: float64 [F] orbit azimuth of each frame.
        kind: scene kind; seed: the seed that reproduces the sequence.
    """

    images: list[np.ndarray]
    cameras: list[Camera]
    wide: np.ndarray
    azimuth_deg: np.ndarray
    kind: str
    seed: int


def orbit_cameras(
    rng: np.random.Generator,
    num_frames: int,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    step_deg: float,
    wide_deg: float,
    wide_every: int,
    radius: float = 5.5,
    elevation_deg: float = 32.0,
) -> tuple[list[Camera], np.ndarray, np.ndarray]:
    """Cameras on an orbit around the origin looking at the scene centre (z = 0.3 m).

    Args:
        rng: random source (start azimuth, small per-frame jitter of the look-at point and roll).
        num_frames: F >= 2.
        K: float64 [3, 3] intrinsics shared by every frame; width, height: image size in pixels.
        step_deg: azimuth step between consecutive frames; wide_deg: the step of a wide-baseline frame.
        wide_every: every ``wide_every``-th step is wide (0: none).
        radius: mean orbit radius (metres); elevation_deg: mean elevation of the camera above the floor plane.

    Returns:
        ``(cameras, wide, azimuth_deg)``: F cameras, bool [F] and float64 [F] as in :class:`RenderedSequence`.
    """
    steps = np.full(num_frames, float(step_deg))
    steps[0] = 0.0
    wide = np.zeros(num_frames, bool)
    if wide_every > 0:
        wide[wide_every::wide_every] = True
    steps[wide] = wide_deg
    azimuth = rng.uniform(0, 360) + np.cumsum(steps)
    phase = np.linspace(0, 2 * np.pi, num_frames)
    cameras = []
    for a, p in zip(np.deg2rad(azimuth), phase, strict=True):
        # Distance and height vary along the orbit so that the cameras' centres are not coplanar-circular
        # (a degenerate configuration for Sim3 alignment checks) and the scale of the scene changes a little.
        distance = radius * (1.0 + 0.12 * np.sin(p))
        elevation = np.deg2rad(elevation_deg + 6.0 * np.cos(1.5 * p))
        center = distance * np.array([np.cos(elevation) * np.cos(a), np.cos(elevation) * np.sin(a), np.sin(elevation)])
        target = np.array([0.0, 0.0, 0.3]) + rng.normal(0, 0.1, 3)
        cameras.append(Camera(K, width, height, look_at(center, target, rng.normal(0, 2.0)), center))
    return cameras, wide, azimuth


def render_sequence(
    seed: int,
    num_frames: int = 24,
    *,
    width: int = 640,
    height: int = 480,
    fov_deg: float = 60.0,
    step_deg: float = 5.0,
    wide_deg: float = 25.0,
    wide_every: int = 6,
    bank: int = 1,
    kind: str = "objects",
) -> RenderedSequence:
    """Renders one orbiting image sequence; a pure function of its arguments.

    Args:
        seed: sequence seed (any non-negative integer).
        num_frames: frames F >= 2.
        width, height: image size in pixels (>= 32).
        fov_deg: horizontal field of view; the principal point is the image centre.
        step_deg, wide_deg, wide_every: orbit steps (see :func:`orbit_cameras`).
        bank: texture volume (0 train, 1 test: default, so that evaluation textures are unseen by the networks).
        kind: scene kind, one of ``SEQUENCE_KINDS``.

    Returns:
        RenderedSequence whose every frame sees the scene (no frame is mostly sky).
    """
    if kind not in SEQUENCE_KINDS:
        raise ValueError(f"kind must be one of {SEQUENCE_KINDS}, got {kind!r}")
    if int(num_frames) != num_frames or num_frames < 2:
        raise ValueError(f"num_frames must be an integer >= 2, got {num_frames!r}")
    if width < 32 or height < 32:
        raise ValueError(f"width and height must be >= 32 pixels, got {width} x {height}")
    rng = np.random.default_rng([DEFAULT_BASE_SEED, 17, seed])
    focal = width / 2 / np.tan(np.deg2rad(fov_deg) / 2)
    K = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
    scene, _pair_cameras = objects_scene(rng)  # the pair sampler is unused: the orbit replaces it
    raycaster = scene.raycasting_scene()
    cameras, wide, azimuth = orbit_cameras(rng, int(num_frames), K, width, height, step_deg=step_deg,
                                           wide_deg=wide_deg, wide_every=wide_every)
    volume = texture_volume(bank)
    lighting = draw_lighting(scene, rng)
    images = []
    for camera in cameras:
        ray = cast_pixels(raycaster, camera)
        images.append(develop(shade(scene, raycaster, camera, ray, volume, lighting), rng))
    return RenderedSequence(images, cameras, wide, azimuth, kind, int(seed))


def write_sequence(sequence: RenderedSequence, folder) -> Path:
    """Writes ``folder/images/frame_XXX.png`` and ``folder/cameras.json``.

    ``cameras.json``: ``{"kind", "seed", "width", "height", "K" (3x3, origin at the top-left pixel's centre),
    "colmap_pinhole": "fx,fy,cx,cy" (COLMAP's PINHOLE parameters, origin at the top-left corner),
    "frames": [{"name", "R_cw" (3x3), "center" (3, metres), "wide"}]}``.

    Returns:
        The ``images`` folder.
    """
    folder = Path(folder)
    images = folder / "images"
    images.mkdir(parents=True, exist_ok=True)
    K = sequence.cameras[0].K
    frames = []
    for index, (image, camera) in enumerate(zip(sequence.images, sequence.cameras, strict=True)):
        name = f"frame_{index:03d}.png"
        cv2.imwrite(str(images / name), image)
        frames.append({"name": name, "R_cw": camera.R_cw.tolist(), "center": camera.center.tolist(),
                       "wide": bool(sequence.wide[index])})
    meta = {"kind": sequence.kind, "seed": sequence.seed, "width": sequence.cameras[0].width,
            "height": sequence.cameras[0].height, "K": K.tolist(),
            "colmap_pinhole": f"{K[0, 0]:.6f},{K[1, 1]:.6f},{K[0, 2] + 0.5:.6f},{K[1, 2] + 0.5:.6f}",
            "frames": frames}
    (folder / "cameras.json").write_text(json.dumps(meta, indent=1))
    return images


def load_sequence(folder) -> dict:
    """Reads ``cameras.json`` of :func:`write_sequence`: the dict, with ``K``, ``R_cw``, ``center`` as arrays."""
    meta = json.loads((Path(folder) / "cameras.json").read_text())
    meta["K"] = np.array(meta["K"], float)
    for frame in meta["frames"]:
        frame["R_cw"] = np.array(frame["R_cw"], float)
        frame["center"] = np.array(frame["center"], float)
    return meta
