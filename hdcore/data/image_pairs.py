"""Seeded calibrated image pairs: two rendered views of one procedural scene with exact geometry.

``render_pair(seed)`` builds a scene (``hdcore.data.scene_kinds``), draws two cameras that see at least
``MIN_COVISIBLE`` of each other's image, adds objects seen in one view only and objects that moved between the
views, and renders each view (``hdcore.data.shading``) through the camera response of ``hdcore.data.noise``.
``hard=True`` widens the pair toward hard real pairs (see ``hdcore.data.essential``); ``wide=True`` puts the
second camera ``WIDE_ORBIT_DEG`` degrees of azimuth around the scene's centre from the first (an orbiting scene
kind, ``hdcore.data.scene_kinds.ORBIT_KINDS``): the relative rotations of loop closures in a sequence or of photos
taken around a landmark, which the default pairs (3-40 degrees apart) never show. Both draw from generators of their
own, so the default pairs of a seed are unchanged.

Pose convention (``../shared/DESIGN.md``): ``x_cam2 = R @ x_cam1 + t``, ``t`` of unit norm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from hdcore.data.cameras import (
    HARD_FOV_DEG,
    LOWRES,
    Camera,
    cast_pixels,
    covisible_fraction,
    relative_pose,
    rotate_camera,
    sample_intrinsics,
)
from hdcore.data.image_scene import Scene, box_mesh, cylinder_mesh, sphere_mesh, yaw_matrix
from hdcore.data.noise import develop
from hdcore.data.scene_kinds import ORBIT_KINDS, SCENE_BUILDERS, SCENE_KINDS, SCENE_WEIGHTS
from hdcore.data.shading import draw_lighting, shade
from hdcore.data.textures import DEFAULT_BASE_SEED, random_material, texture_volume

__all__ = ["MIN_COVISIBLE", "WIDE_ORBIT_DEG", "RenderedPair", "render_pair"]


MIN_COVISIBLE = 0.3  # fraction of each image's pixels seen (unoccluded) by the other camera
# Azimuth step of a wide pair around the scene's centre (degrees, either sense). The default samplers stop at
# 35-40; an orbiting sequence closes its loop across up to 180 (benchmarks/sfm.py's frames 0 and 12-23).
WIDE_ORBIT_DEG = (35.0, 180.0)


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


def _transients(scene: Scene, camera: Camera, raycaster, rng, count=None) -> tuple[list, list]:
    """Objects standing on the ground between a camera and the scene (people, cars, bags, bushes)."""
    meshes, materials = [], []
    ray = cast_pixels(raycaster, camera, 4 * LOWRES)
    ground = np.flatnonzero(np.isfinite(ray["depth"]) & (ray["depth"] > 2.0 * scene.transient_scale))
    for _ in range(rng.integers(*(count or scene.transients)) if len(ground) else 0):
        i = rng.choice(ground)
        point = camera.center + ray["depth"][i] * rng.uniform(0.35, 0.9) * ray["directions"][i]
        base = np.array([point[0], point[1], scene.ground(point[0], point[1])])
        size = scene.transient_scale * rng.uniform(0.3, 1.0)
        shape = rng.integers(3)
        if shape == 0:  # a person or a post
            mesh = cylinder_mesh(size * 0.15, size, base)
        elif shape == 1:  # a car, a crate
            dims = size * rng.uniform([0.5, 0.3, 0.4], [2.5, 1.0, 0.9])
            mesh = box_mesh(dims, base + [0, 0, dims[2] / 2], rng.uniform(0, 180))
        else:  # a bush, a ball
            mesh = sphere_mesh(size * 0.3, base + [0, 0, size * 0.3])
        meshes.append(mesh)
        materials.append(dict(random_material(rng, 0.01 * scene.transient_scale), anchor=base.astype(np.float32),
                              rotation=np.eye(3, dtype=np.float32)))
    return meshes, materials


def _harden(poses, hard_rng):
    """Hard pairs: camera 2 farther from camera 1 (up to 1.8x), rolled by up to 60 and turned by up to 15 degrees."""
    (center1, rotation1), (center2, rotation2) = poses
    center2 = center1 + (center2 - center1) * hard_rng.uniform(1.0, 1.8)
    rotation2 = rotate_camera(rotation2, hard_rng.uniform(-15, 15), hard_rng.uniform(-8, 8), hard_rng.uniform(-60, 60))
    return [(center1, rotation1), (center2, rotation2)]


def _draw_cameras(scene: Scene, raycaster, camera_sampler, rng, max_tries: int = 60, hard_rng=None, wide_rng=None):
    same_camera = scene.outdoor is False and rng.random() < 0.7
    fov = HARD_FOV_DEG if hard_rng is not None else (35.0, 80.0)
    for _ in range(max_tries):
        if wide_rng is not None:
            poses = camera_sampler(rng, delta_deg=wide_rng.uniform(*WIDE_ORBIT_DEG) * wide_rng.choice([-1, 1]))
        else:
            poses = camera_sampler(rng)
        if hard_rng is not None:
            poses = _harden(poses, hard_rng)
        if not all(scene.free(center) for center, _ in poses):
            continue
        intrinsics = [sample_intrinsics(rng, fov)]
        intrinsics.append(intrinsics[0] if same_camera else sample_intrinsics(rng, fov))
        cameras = [Camera(K, w, h, R_cw, center) for (center, R_cw), (K, w, h) in zip(poses, intrinsics, strict=False)]
        rays = [cast_pixels(raycaster, camera, LOWRES) for camera in cameras]
        if any(np.isfinite(ray["depth"]).mean() < 0.5 or np.median(ray["depth"]) < 0.5 for ray in rays):
            continue
        if any(np.mean(np.sum(ray["normals"] * ray["directions"], 1) > 0) > 0.02 for ray in rays):
            continue  # a camera inside a solid sees back faces
        covisible = min(covisible_fraction(rays[0], cameras[0], rays[1], cameras[1], LOWRES),
                        covisible_fraction(rays[1], cameras[1], rays[0], cameras[0], LOWRES))
        if covisible >= MIN_COVISIBLE:
            return cameras, covisible
    return None


def render_pair(seed: int, *, bank: int = 0, kind: str | None = None, hard: bool = False,
                wide: bool = False) -> RenderedPair:
    """Renders one calibrated image pair; a pure function of its arguments.

    Args:
        seed: pair seed (any non-negative integer).
        bank: texture volume index (train 0, test 1) so that test textures are unseen.
        kind: scene kind, or None to draw one with probabilities ``SCENE_WEIGHTS`` (for a wide pair: one of
            ``ORBIT_KINDS``, with the same weights).
        hard: widen the pair toward hard real pairs (module docstring); its draws come from a generator of its
            own, so ``hard=False`` pairs are the same as before it existed.
        wide: the second camera ``WIDE_ORBIT_DEG`` degrees of azimuth around the scene's centre from the first
            (relative rotations of about 35-180 degrees); a generator of its own, as for ``hard``.

    Returns:
        RenderedPair whose cameras see at least ``MIN_COVISIBLE`` of each other's image.

    Raises:
        ValueError: an unknown ``kind``, or ``wide=True`` with a kind whose cameras do not orbit a centre.
    """
    if kind is not None and kind not in SCENE_KINDS:
        raise ValueError(f"kind must be one of {SCENE_KINDS}, got {kind!r}")
    if wide and kind is not None and kind not in ORBIT_KINDS:
        raise ValueError(f"a wide pair needs an orbiting scene kind ({', '.join(ORBIT_KINDS)}), got {kind!r}")
    rng = np.random.default_rng([DEFAULT_BASE_SEED, 11, seed])
    hard_rng = np.random.default_rng([DEFAULT_BASE_SEED, 12, seed]) if hard else None
    wide_rng = np.random.default_rng([DEFAULT_BASE_SEED, 13, seed]) if wide else None
    kind = kind or str(rng.choice(SCENE_KINDS, p=SCENE_WEIGHTS))
    if wide_rng is not None and kind not in ORBIT_KINDS:
        weights = np.array([SCENE_WEIGHTS[SCENE_KINDS.index(name)] for name in ORBIT_KINDS])
        kind = str(wide_rng.choice(ORBIT_KINDS, p=weights / weights.sum()))
    while True:
        scene, camera_sampler = SCENE_BUILDERS[kind](rng)
        raycaster = scene.raycasting_scene()
        drawn = _draw_cameras(scene, raycaster, camera_sampler, rng, hard_rng=hard_rng, wide_rng=wide_rng)
        if drawn is not None:
            break
    (camera1, camera2), covisible = drawn
    volume = texture_volume(bank)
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
                mesh = o3d.geometry.TriangleMesh(mesh).rotate(yaw_matrix(yaw), center=anchor).translate([*shift, 0])
                material = dict(material, anchor=(anchor + [*shift, 0]).astype(np.float32),
                                rotation=yaw_matrix(yaw).astype(np.float32))
            meshes.append(mesh)
            materials.append(material)
        view = Scene(scene.meshes, scene.materials + materials, scene.outdoor, scene.light, scene.lamp)
        view_raycaster = scene.raycasting_scene(meshes)
        lighting = draw_lighting(scene, rng, lighting)
        ray = cast_pixels(view_raycaster, camera)
        images.append(develop(shade(view, view_raycaster, camera, ray, volume, lighting), rng, hard_rng))
        depths.append(ray["depth"].reshape(ray["shape"]))
    R, t = relative_pose(camera1, camera2)
    return RenderedPair(images[0], images[1], depths[0], depths[1], camera1, camera2, R, t / np.linalg.norm(t),
                        kind, int(seed), covisible, float(lighting.appearance))
