"""Solid textures of the image-pair scenes: materials, the periodic band-limited noise volume, and patterns.

Texture is 3D solid band-limited noise evaluated at the hit points (view-consistent by construction, so SIFT
matches across views), shaped per material into fBm, spots, marble veins, tiles / bricks and facade windows. Each
noise band fades out where it would be finer than ~2 pixels (no aliasing, which would be view-dependent). Texture
volumes are pure functions of their bank (train 0, test 1), so test textures are unseen.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import torch
from scipy import ndimage

__all__ = [
    "BAND_FEATURE_CELLS",
    "DEFAULT_BASE_SEED",
    "KIND_FACADE",
    "KIND_FBM",
    "KIND_MARBLE",
    "KIND_SPOTS",
    "KIND_TILES",
    "OCTAVE",
    "VOLUME_SIZE",
    "facade_material",
    "make_material",
    "material_pattern",
    "random_material",
    "sample_volume",
    "surface_uv",
    "texture_volume",
]


DEFAULT_BASE_SEED = 20200614  # root of the image renderer's seed streams; the seed paper's CVPR 2020 date


VOLUME_SIZE = 96  # texture volume cells per axis (periodic)
_BAND_SIGMAS = ((4.0, 8.0), (1.6, 3.2), (0.7, 1.4))  # difference-of-Gaussian bands, in cells
OCTAVE = 6.0  # the coarse lookup samples the volume at 1/6 of the fine lookup's frequency
# Typical blob size of each of the 6 bands (coarse lookup's 3 bands, then the fine lookup's), in fine cells: a
# 1/f-like spectrum over a factor ~30 of scales, as natural surfaces have.
BAND_FEATURE_CELLS = np.array([10.0 * OCTAVE, 4.0 * OCTAVE, 1.8 * OCTAVE, 10.0, 4.0, 1.8], np.float32)


KIND_FBM, KIND_SPOTS, KIND_MARBLE, KIND_TILES, KIND_FACADE = range(5)


def make_material(rng: np.random.Generator, kind: int, cell_m: float, **params) -> dict:
    """Random texture placement (rotation, offset), cell size (metres per noise cell), two colours, a salt.

    Textures live in each object's own frame (see ``Scene.add``), so instances of one prototype that share a
    material look identical, as repeated buildings, cars and chairs do: a source of confident false matches.
    """
    rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    # Strong albedo contrast (a dark and a bright tone of one hue): SIFT's DoG threshold needs ~10 grey levels.
    base = rng.uniform(0.45, 1.0, 3)
    tint = base * rng.uniform(0.05, 0.25) + rng.uniform(0, 0.05, 3)
    if rng.random() < 0.5:
        base, tint = tint, base
    # Spectral profile: relative weight of the 6 bands (coarse to fine), different per material.
    weights = (BAND_FEATURE_CELLS / 10.0) ** rng.uniform(-0.4, 0.3) * rng.uniform(0.6, 1.0, 6)
    material = {"kind": kind, "transform": (rotation / cell_m).astype(np.float32), "cells_per_m": 1.0 / cell_m,
                "weights": (weights / np.sqrt(np.sum(weights**2)) * 1.6).astype(np.float32),
                "offset": rng.uniform(0, VOLUME_SIZE, 3).astype(np.float32), "salt": int(rng.integers(1 << 20)),
                "color1": tint.astype(np.float32), "color2": base.astype(np.float32), "size": (1.0, 1.0), "fill": 0.6}
    material.update(params)
    return material


def random_material(rng, cell_m: float, kinds=(KIND_FBM, KIND_SPOTS, KIND_MARBLE, KIND_TILES)) -> dict:
    """A material of one of ``kinds``; tiles get a tile size of 20-80 noise cells (repeated structure)."""
    kind = int(rng.choice(kinds))
    cell = cell_m * rng.uniform(0.6, 1.6)
    if kind == KIND_TILES:
        return make_material(rng, kind, cell, size=tuple(cell * rng.uniform(20, 80, 2)), fill=rng.uniform(0.04, 0.12),
                         modular=bool(rng.random() < 0.5))
    return make_material(rng, kind, cell)


def facade_material(rng) -> dict:
    """A facade: brick / panel tiles or windows, repeating one module exactly in 60 % of the cases."""
    # Real facades repeat one module (window and wall) or one panel; many of ours do so exactly.
    modular = bool(rng.random() < 0.6)
    if rng.random() < 0.5:  # brick or panel walls
        return make_material(rng, KIND_TILES, 0.06, size=(rng.uniform(0.6, 2.0), rng.uniform(0.4, 1.2)), fill=0.08,
                         modular=modular)
    return make_material(rng, KIND_FACADE, 0.08, size=(rng.uniform(2.5, 4.5), rng.uniform(2.8, 3.8)),
                     fill=rng.uniform(0.35, 0.65), modular=modular)


@lru_cache(maxsize=2)
def texture_volume(bank: int) -> torch.Tensor:
    """Periodic band-limited noise: float32 [1, 3, G + 1, G + 1, G + 1], one unit-variance band per channel.

    Pure function of ``bank`` (cached because it takes ~1 s); the extra plane repeats plane 0 so that trilinear
    interpolation wraps around.
    """
    white = np.random.default_rng([DEFAULT_BASE_SEED, 7, bank]).normal(size=(VOLUME_SIZE,) * 3)
    bands = []
    for fine, coarse in _BAND_SIGMAS:
        band = ndimage.gaussian_filter(white, fine, mode="wrap") - ndimage.gaussian_filter(white, coarse, mode="wrap")
        bands.append((band - band.mean()) / band.std())
    volume = np.stack(bands).astype(np.float32)
    volume = np.pad(volume, ((0, 0), (0, 1), (0, 1), (0, 1)), mode="wrap")
    return torch.from_numpy(volume)[None]


def sample_volume(volume: torch.Tensor, cells: np.ndarray) -> np.ndarray:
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


def surface_uv(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """2D surface coordinates in metres: (x, y) on horizontal faces, (along, z) on vertical ones."""
    tangent = np.stack([-normals[:, 1], normals[:, 0]], axis=1)
    tangent /= np.maximum(np.sqrt(np.sum(tangent * tangent, axis=1, keepdims=True)), 1e-9)
    along = np.sum(points[:, :2] * tangent, axis=1)
    horizontal = np.abs(normals[:, 2]) > 0.7
    return np.stack([np.where(horizontal, points[:, 0], along), np.where(horizontal, points[:, 1], points[:, 2])], 1)


def material_pattern(material: dict, cells, noise, fine, points, normals, depth, cosine, focal) -> np.ndarray:
    """Grey value in [0, 1] of one material at its pixels.

    ``noise`` is the material's weighted band sum (unit-ish variance, bands already faded by level of detail),
    ``fine`` the sum of the fine lookup's bands only (detail on tiles and windows).
    """
    kind = material["kind"]
    fbm = 0.5 + 0.5 * np.tanh(noise)
    if kind == KIND_FBM:
        return fbm
    if kind == KIND_SPOTS:
        return 0.1 + 0.8 / (1 + np.exp(-4 * noise))
    if kind == KIND_MARBLE:
        return 0.5 + 0.3 * np.sin(cells[:, 0] * 0.3 + 2.0 * noise) + 0.2 * np.tanh(fine)
    # Tiles / bricks and facade windows on surface coordinates: repeated structure, as on real buildings.
    width, height = material["size"]
    uv = surface_uv(points, normals) / np.array([width, height], np.float32)
    row = np.floor(uv[:, 1])
    shift = 0.5 * np.mod(row, 2) if kind == KIND_TILES else 0.0
    col = np.floor(uv[:, 0] + shift)
    fu, fv = uv[:, 0] + shift - col, uv[:, 1] - row
    cell_px = height * focal / np.maximum(depth, 1e-6) * np.maximum(cosine, 0.2)
    brick = _hash(row, col, material["salt"])
    fill = material["fill"]
    if kind == KIND_TILES:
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
