"""Room and object scenes of the 3D scan pairs: a furnished room shell, a single object, a table-top.

Rooms: floor, ceiling, walls with door and window openings (sometimes a partition wall), furniture of
``hdcore.data.furniture`` and clutter at many sizes, metres, world frame z up with the floor at z = 0. Objects and
table-tops are built unscaled (about 1 m); ``hdcore.data.scan_pairs`` scales them to 0.2-0.5 m.
"""

from __future__ import annotations

import itertools

import numpy as np

from hdcore.data.furniture import FURNITURE, add_clutter, scatter_clutter
from hdcore.data.meshes import Mesh, add_box, add_cylinder, yaw_rotation
from hdcore.geometry.rigid import random_rotation

__all__ = ["furnished_room", "random_object", "tabletop"]


def _wall(mesh: Mesh, rng, start, direction, length, height, thickness=0.1) -> None:
    """A wall from ``start`` along unit ``direction`` (xy), with random door / window openings."""
    openings = []  # (u0, u1, bottom, top) along the wall
    if rng.random() < 0.5 and length > 1.5:
        w = rng.uniform(0.8, 1.0)
        u = rng.uniform(0.2, length - w - 0.2)
        openings.append((u, u + w, 0.0, min(height - 0.1, rng.uniform(2.0, 2.2))))
    for _ in range(rng.integers(0, 3)):
        w = rng.uniform(0.6, 1.6)
        if length - w - 0.4 <= 0.2:
            continue
        u = rng.uniform(0.2, length - w - 0.2)
        if all(u + w + 0.2 < a or u > b + 0.2 for a, b, _, _ in openings):
            openings.append((u, u + w, rng.uniform(0.7, 1.0), min(height - 0.2, rng.uniform(1.8, 2.2))))
    cuts = sorted({0.0, length, *[o[0] for o in openings], *[o[1] for o in openings]})
    direction = np.asarray(direction, dtype=np.float64)
    normal = np.array([-direction[1], direction[0]])  # points into the room
    R = yaw_rotation(np.arctan2(direction[1], direction[0]))
    for u0, u1 in itertools.pairwise(cuts):
        inside = [o for o in openings if o[0] <= u0 and u1 <= o[1]]
        spans = [(0.0, height)] if not inside else [(0.0, inside[0][2]), (inside[0][3], height)]
        for z0, z1 in spans:
            if z1 - z0 > 1e-3:
                xy = np.asarray(start) + direction * (u0 + u1) / 2 - normal * thickness / 2
                add_box(mesh, (u1 - u0, thickness, z1 - z0), (*xy, (z0 + z1) / 2), R)
    for _ in range(rng.integers(1, 6)):  # pictures, boards, shelves on the wall
        w, h = rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.0)
        u = rng.uniform(w / 2, max(w / 2 + 1e-3, length - w / 2))
        if any(a - w / 2 < u < b + w / 2 for a, b, _, _ in openings):
            continue
        depth = rng.uniform(0.01, 0.05) if rng.random() < 0.7 else rng.uniform(0.15, 0.3)
        xy = np.asarray(start) + direction * u + normal * depth / 2
        add_box(mesh, (w, depth, h), (*xy, rng.uniform(0.9, min(2.0, height - h / 2 - 0.05))), R)
    if rng.random() < 0.5:  # skirting board
        xy = np.asarray(start) + direction * length / 2 + normal * 0.01
        add_box(mesh, (length, 0.02, 0.08), (*xy, 0.04), R)


def furnished_room(rng) -> tuple[Mesh, np.ndarray, list]:
    """A furnished room; returns (mesh, interior size (W, D, H), occupied footprints [(x, y, r)])."""
    mesh = Mesh()
    W, D, H = rng.uniform(3.0, 8.0), rng.uniform(3.0, 7.0), rng.uniform(2.4, 3.2)
    add_box(mesh, (W + 0.4, D + 0.4, 0.1), (W / 2, D / 2, -0.05))
    add_box(mesh, (W + 0.4, D + 0.4, 0.1), (W / 2, D / 2, H + 0.05))
    corners = [(0, 0), (W, 0), (W, D), (0, D)]
    for i in range(4):  # counter-clockwise, so the left normal points inside
        a, b = np.array(corners[i], float), np.array(corners[(i + 1) % 4], float)
        _wall(mesh, rng, a, (b - a) / np.linalg.norm(b - a), np.linalg.norm(b - a), H)
    occupied: list[tuple[float, float, float]] = []
    if rng.random() < 0.3:  # partition wall making an L-shaped space
        length = rng.uniform(0.3, 0.6) * D
        x = rng.uniform(0.35, 0.65) * W
        add_box(mesh, (0.1, length, H), (x, length / 2, H / 2))
        occupied += [(x, y, 0.3) for y in np.arange(0, length, 0.4)]
    for _ in range(rng.integers(0, 4)):  # ceiling lights
        add_cylinder(
            mesh,
            rng.uniform(0.1, 0.3),
            0.05,
            (rng.uniform(0.5, W - 0.5), rng.uniform(0.5, D - 0.5), H - 0.025),
        )

    names = list(FURNITURE)
    weights = np.array([FURNITURE[n][1] for n in names])
    for _ in range(rng.integers(6, 20)):
        name = rng.choice(names, p=weights / weights.sum())
        builder, _, against_wall = FURNITURE[name]
        local, (hx, hy), surfaces = builder(rng, H)
        radius = float(np.hypot(hx, hy))
        for _try in range(15):
            if against_wall:  # back to a random wall, facing into the room
                side = rng.integers(4)
                yaw = [0.0, np.pi / 2, np.pi, -np.pi / 2][side]  # rotates the local back (+y) onto the wall
                along = [W, D, W, D][side]
                u = rng.uniform(min(hx + 0.05, along / 2), max(along - hx - 0.05, along / 2))
                gap = hy + rng.uniform(0.0, 0.05)
                x, y = [(u, D - gap), (gap, u), (W - u, gap), (W - gap, D - u)][side]
            else:
                x, y = (
                    rng.uniform(radius * 0.7, W - radius * 0.7),
                    rng.uniform(radius * 0.7, D - radius * 0.7),
                )
                yaw = rng.uniform(0, 2 * np.pi)
            if all(np.hypot(x - ox, y - oy) > 0.7 * (radius + orad) for ox, oy, orad in occupied):
                break
        else:
            continue
        R = yaw_rotation(yaw)
        mesh.extend(local, R, (x, y, 0.0))
        occupied.append((x, y, radius))
        for surface in surfaces:
            scatter_clutter(mesh, rng, surface, int(rng.integers(2, 14)), (0.04, 0.3), R, (x, y, 0.0))
    for _ in range(rng.integers(10, 40)):  # floor clutter
        size = float(np.exp(rng.uniform(np.log(0.05), np.log(0.5))))
        x, y = rng.uniform(0.2, W - 0.2), rng.uniform(0.2, D - 0.2)
        add_clutter(mesh, rng, size, (x, y), 0.0)
    return mesh, np.array([W, D, H]), occupied


# ---------------------------------------------------------------------------------------------- objects


def random_object(rng) -> Mesh:
    """A single object of random composition, unscaled (about 1 m), resting on z = 0."""
    mesh = Mesh()
    style = rng.choice(["furniture", "composite", "clutter"])
    if style == "furniture":
        name = rng.choice(
            ["table", "round_table", "chair", "sofa", "bed", "cabinet", "bookshelf", "lamp", "plant"]
        )
        local, _, _ = FURNITURE[name][0](rng, 1.0)
        mesh.extend(local, np.eye(3), (0, 0, 0))
    elif style == "clutter":
        add_clutter(mesh, rng, 1.0, (0.0, 0.0), 0.0)
        for _ in range(rng.integers(0, 3)):
            add_clutter(mesh, rng, rng.uniform(0.2, 0.5), rng.uniform(-0.5, 0.5, 2), 0.0)
    else:  # a core primitive with parts attached around it
        core = rng.uniform(0.3, 0.7, 3)
        add_box(mesh, core, (0, 0, core[2] / 2), yaw_rotation(rng.uniform(0, np.pi)))
        for _ in range(rng.integers(2, 6)):
            part = Mesh()
            add_clutter(part, rng, rng.uniform(0.15, 0.5), (0.0, 0.0), 0.0)
            direction = rng.normal(size=3)
            direction[2] = abs(direction[2])
            direction /= np.linalg.norm(direction)
            mesh.extend(part, random_rotation(rng), direction * core / 2 + (0, 0, core[2] / 2))
    return mesh


def tabletop(rng) -> Mesh:
    """A small board with a few objects on it, unscaled (board about 1 m)."""
    mesh = Mesh()
    w, d = rng.uniform(0.7, 1.0), rng.uniform(0.5, 1.0)
    add_box(mesh, (w, d, 0.05), (0, 0, -0.025))
    scatter_clutter(
        mesh,
        rng,
        (-w / 2 + 0.1, -d / 2 + 0.1, w / 2 - 0.1, d / 2 - 0.1, 0.0),
        int(rng.integers(2, 7)),
        (0.12, 0.4),
    )
    return mesh
