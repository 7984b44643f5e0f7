"""Illumination and shading of the image-pair renderer: per-view lighting, textured Lambertian radiance, sky.

Lambertian (view-independent) shading under a sun with ray-cast shadows outdoors, a lamp and ambient light indoors;
the sky is a camera-independent dome of clouds at infinity that drifts between photos. Photos of a pair may be taken
at other times of day (lighting changes) or a season apart (a per-view change of the surfaces' fine texture).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from hdcore.data.cameras import Camera
from hdcore.data.image_scene import Scene, sun_direction
from hdcore.data.textures import (
    BAND_FEATURE_CELLS,
    OCTAVE,
    VOLUME_SIZE,
    material_pattern,
    sample_volume,
    surface_uv,
)

__all__ = ["Lighting", "draw_lighting", "shade"]


_HORIZON = np.array([0.9, 0.6, 0.35], np.float32)  # sky colours (linear RGB)
_ZENITH = np.array([0.3, 0.5, 0.9], np.float32)


@dataclass(frozen=True)
class Lighting:
    """One view's illumination: photos of a pair may be taken at other times of day, lamps switched."""

    sun: np.ndarray  # unit direction towards the sun (world)
    sun_strength: float
    ambient: float
    lamp: np.ndarray | None  # indoor point light position (world), None outdoors
    lamp_strength: float
    cloud_offset: np.ndarray  # clouds drift between photos
    appearance: float = 0.0  # amplitude of this view's own texture change (weathering, wet / dry, season)
    appearance_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))


def draw_lighting(scene: Scene, rng, base: Lighting | None = None) -> Lighting:
    """The first view's lighting, or (given ``base``) a second view's: the same or changed, at random."""
    if base is None:  # most photo pairs show the same surfaces; some were taken a season or a rain apart
        appearance = scene.appearance * rng.uniform() ** 2 if rng.random() < 0.6 else 0.0
    else:
        appearance = base.appearance
    offset = rng.uniform(0, VOLUME_SIZE, 3)
    if base is not None and rng.random() < 0.4:
        return Lighting(base.sun, base.sun_strength, base.ambient, base.lamp, base.lamp_strength,
                         base.cloud_offset + rng.normal(0, 2, 3), appearance, offset)
    sun = scene.light if base is None else sun_direction(rng)
    lamp = None if scene.lamp is None else scene.lamp + (0 if base is None else rng.normal(0, 0.5, 3))
    return Lighting(sun, rng.uniform(0.4, 1.1), rng.uniform(0.2, 0.45), lamp,
                     rng.uniform(0.0, 1.2), rng.uniform(0, VOLUME_SIZE, 3), appearance, offset)


def shade(scene: Scene, raycaster, camera: Camera, ray: dict, volume, lighting: Lighting) -> np.ndarray:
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
            uv = surface_uv(texture_points, local_normals[part])
            size = np.array(material["size"], np.float32)
            texture_points = np.zeros_like(texture_points)
            texture_points[:, :2] = np.mod(uv + size / 2 * (np.floor(uv[:, 1:2] / size[1]) % 2) * [1, 0], size)
        cells[part] = texture_points @ material["transform"].T + material["offset"]
    # Two lookups, OCTAVE apart in scale, give 6 bands.
    fine = sample_volume(volume, cells)
    if lighting.appearance > 0:  # this view's own change of the surfaces' detail: a view-specific solid noise
        fine += lighting.appearance * sample_volume(volume, cells + lighting.appearance_offset)
    bands = np.concatenate([sample_volume(volume, cells / OCTAVE), fine], axis=1)
    # Level of detail: the pixel footprint in cells, stretched on oblique surfaces; bands finer than ~2 px fade
    # to their mean (zero), as a mip-map would, so that nothing aliases.
    footprint_m = depth / camera.K[0, 0] / cosine
    albedo = np.empty_like(points)
    for m, part in slices:
        material = scene.materials[m]
        alpha = np.clip(BAND_FEATURE_CELLS / (footprint_m[part, None] * (1.5 * material["cells_per_m"])) - 1.0, 0, 1)
        weighted = bands[part] * alpha * material["weights"]
        value = material_pattern(material, cells[part], weighted.sum(1), weighted[:, 3:].sum(1), local_points[part],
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
        coarse = sample_volume(volume, (sky_unit * 60.0 + lighting.cloud_offset) / OCTAVE)
        cloud = (1 / (1 + np.exp(-3 * (coarse[:, 0] + 0.5 * coarse[:, 1]) + 2)))[:, None]
        colour = _HORIZON + (_ZENITH - _HORIZON) * np.clip(sky_unit[:, 2:3], 0, 1) ** 0.5
        radiance[sky] = (colour * (1 - cloud) + 0.95 * cloud) * (1.0 if scene.outdoor else 0.1)
    return radiance.reshape(*ray["shape"], 3)
