"""Furniture and clutter of the 3D scan scenes, built from the primitives of ``hdcore.data.meshes``.

Each builder draws its sizes from a ``numpy.random.Generator`` in a fixed order (so a seed always gives the same
piece) and returns ``(mesh, footprint half-extents (x, y), support surfaces [(x0, y0, x1, y1, z)])`` in a local
frame: footprint centred at the origin, floor at z = 0, facing -y (its back at +y); metres throughout.
``FURNITURE`` maps a name to ``(builder(rng, room_height), relative frequency, placed against a wall)``.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial.transform import Rotation

from hdcore.data.meshes import (
    Mesh,
    add_box,
    add_cone,
    add_cylinder,
    add_ellipsoid,
    add_torus,
    yaw_rotation,
)

__all__ = ["FURNITURE", "add_clutter", "scatter_clutter"]


def _table(rng, round_top=False):
    mesh = Mesh()
    h = rng.uniform(0.45, 0.8)
    top = rng.uniform(0.025, 0.05)
    if round_top:
        r = rng.uniform(0.35, 0.6)
        add_cylinder(mesh, r, top, (0, 0, h - top / 2))
        add_cylinder(mesh, rng.uniform(0.03, 0.06), h - top, (0, 0, (h - top) / 2))
        add_cylinder(mesh, rng.uniform(0.2, 0.3), 0.03, (0, 0, 0.015))
        return mesh, (r, r), [(-0.7 * r, -0.7 * r, 0.7 * r, 0.7 * r, h)]
    w, d = rng.uniform(0.6, 1.8), rng.uniform(0.5, 1.0)
    add_box(mesh, (w, d, top), (0, 0, h - top / 2))
    leg = rng.uniform(0.03, 0.07)
    inset = rng.uniform(0.02, 0.1)
    for sx in (-1, 1):
        for sy in (-1, 1):
            centre = (sx * (w / 2 - inset - leg / 2), sy * (d / 2 - inset - leg / 2), (h - top) / 2)
            if rng.random() < 0.5:
                add_box(mesh, (leg, leg, h - top), centre)
            else:
                add_cylinder(mesh, leg / 2, h - top, centre)
    if rng.random() < 0.4:  # desk drawer block under one side
        dw = rng.uniform(0.3, 0.45)
        add_box(mesh, (dw, d * 0.9, h * 0.75), (w / 2 - dw / 2 - inset, 0, h * 0.375 + 0.05 * h))
    return mesh, (w / 2, d / 2), [(-w / 2 + 0.05, -d / 2 + 0.05, w / 2 - 0.05, d / 2 - 0.05, h)]


def _chair(rng):
    mesh = Mesh()
    s, h = rng.uniform(0.38, 0.5), rng.uniform(0.4, 0.48)
    add_box(mesh, (s, s, 0.05), (0, 0, h))
    leg = rng.uniform(0.025, 0.045)
    for sx in (-1, 1):
        for sy in (-1, 1):
            add_box(mesh, (leg, leg, h), (sx * (s / 2 - leg), sy * (s / 2 - leg), h / 2))
    back = rng.uniform(0.3, 0.5)
    add_box(mesh, (s, 0.04, back), (0, s / 2 - 0.02, h + back / 2 + 0.03))
    return mesh, (s / 2, s / 2), [(-s / 3, -s / 3, s / 3, s / 3, h + 0.025)]


def _sofa(rng):
    mesh = Mesh()
    w, d = rng.uniform(1.2, 2.3), rng.uniform(0.75, 1.0)
    seat = rng.uniform(0.38, 0.48)
    arm_w = rng.uniform(0.12, 0.25)
    add_box(mesh, (w, d, seat), (0, 0, seat / 2))
    back = rng.uniform(0.35, 0.5)
    add_box(mesh, (w, 0.2, back), (0, d / 2 - 0.1, seat + back / 2))
    for sx in (-1, 1):
        add_box(mesh, (arm_w, d, 0.22), (sx * (w / 2 - arm_w / 2), 0, seat + 0.11))
    for _i in range(rng.integers(0, 3)):  # cushions
        add_ellipsoid(mesh, (0.2, 0.08, 0.18), (rng.uniform(-w / 3, w / 3), d / 2 - 0.25, seat + 0.2))
    return mesh, (w / 2, d / 2), [(-w / 2 + arm_w, -d / 2 + 0.1, w / 2 - arm_w, d / 2 - 0.3, seat)]


def _bed(rng):
    mesh = Mesh()
    w, length = rng.uniform(0.9, 1.8), rng.uniform(1.9, 2.1)
    h = rng.uniform(0.4, 0.6)
    add_box(mesh, (w, length, h), (0, 0, h / 2))
    head = rng.uniform(0.5, 1.0)
    add_box(mesh, (w + 0.04, 0.06, h + head), (0, length / 2 + 0.03, (h + head) / 2))
    for i in range(1 if w < 1.2 else 2):
        x = 0.0 if w < 1.2 else (-1) ** i * w / 4
        add_ellipsoid(mesh, (min(0.3, w / 4), 0.18, 0.07), (x, length / 2 - 0.25, h + 0.05))
    return mesh, (w / 2, length / 2), [(-w / 2 + 0.1, -length / 2 + 0.1, w / 2 - 0.1, length / 2 - 0.5, h)]


def _cabinet(rng):
    mesh = Mesh()
    w, d, h = rng.uniform(0.4, 1.4), rng.uniform(0.35, 0.6), rng.uniform(0.5, 2.0)
    add_box(mesh, (w, d, h), (0, 0, h / 2))
    doors = int(rng.integers(1, 4))
    for i in range(doors):  # handles
        x = -w / 2 + (i + 0.5) * w / doors
        add_cylinder(mesh, 0.01, 0.12, (x, -d / 2 - 0.015, h * rng.uniform(0.4, 0.8)))
    return mesh, (w / 2, d / 2), [(-w / 2 + 0.03, -d / 2 + 0.03, w / 2 - 0.03, d / 2 - 0.03, h)]


def _bookshelf(rng):
    mesh = Mesh()
    w, d, h = rng.uniform(0.6, 1.4), rng.uniform(0.25, 0.4), rng.uniform(1.0, 2.2)
    t = 0.02
    for sx in (-1, 1):
        add_box(mesh, (t, d, h), (sx * (w / 2 - t / 2), 0, h / 2))
    add_box(mesh, (w, t, h), (0, d / 2 - t / 2, h / 2))
    shelves = int(rng.integers(3, 6))
    heights = np.linspace(0.0, h - t, shelves + 1)
    for z in heights:
        add_box(mesh, (w - 2 * t, d - t, t), (0, -t / 2, z + t / 2))
    for z0, z1 in itertools.pairwise(heights):  # books
        x = -w / 2 + t
        while x < w / 2 - t - 0.05 and rng.random() < 0.93:
            bw = rng.uniform(0.015, 0.06)
            bh = min(rng.uniform(0.15, 0.32), z1 - z0 - t - 0.01)
            bd = rng.uniform(0.6, 0.95) * (d - t)
            if bh > 0.05:
                lean = Rotation.from_euler("y", rng.normal(0, 0.05)).as_matrix()
                add_box(mesh, (bw, bd, bh), (x + bw / 2, -t / 2 + (d - t - bd) / 2 * 0.9, z0 + t + bh / 2), lean)
            x += bw + rng.uniform(0.0, 0.03) + (0.15 if rng.random() < 0.08 else 0.0)
    return mesh, (w / 2, d / 2), [(-w / 2 + t, -d / 2 + t, w / 2 - t, d / 2 - t, h)]


def _lamp(rng):
    mesh = Mesh()
    h = rng.uniform(1.2, 1.8)
    add_cylinder(mesh, rng.uniform(0.1, 0.16), 0.03, (0, 0, 0.015))
    add_cylinder(mesh, 0.012, h, (0, 0, h / 2))
    shade = rng.uniform(0.12, 0.22)
    if rng.random() < 0.5:
        add_cone(mesh, shade, 0.25, (0, 0, h))
    else:
        add_cylinder(mesh, shade, 0.22, (0, 0, h))
    return mesh, (0.2, 0.2), []


def _plant(rng):
    mesh = Mesh()
    pot_r, pot_h = rng.uniform(0.1, 0.2), rng.uniform(0.2, 0.4)
    add_cylinder(mesh, pot_r, pot_h, (0, 0, pot_h / 2))
    for _ in range(rng.integers(3, 8)):
        r = rng.uniform(0.08, 0.2)
        add_ellipsoid(
            mesh, (r, r, r * rng.uniform(0.7, 1.3)), (*rng.normal(0, pot_r, 2), pot_h + rng.uniform(0.1, 0.6))
        )
    return mesh, (pot_r + 0.15, pot_r + 0.15), []


def _radiator(rng):
    mesh = Mesh()
    w, h = rng.uniform(0.6, 1.5), rng.uniform(0.4, 0.7)
    fins = int(w / 0.06)
    for i in range(fins):
        add_box(mesh, (0.03, 0.08, h), (-w / 2 + (i + 0.5) * w / fins, 0, 0.15 + h / 2))
    return mesh, (w / 2, 0.05), []


def _boxes(rng):
    mesh = Mesh()
    z, top = 0.0, None
    half = np.zeros(2)
    for _ in range(rng.integers(1, 4)):
        size = rng.uniform(0.2, 0.6, 3) * (0.8 if top is not None else 1.0)
        add_box(mesh, size, (*rng.normal(0, 0.03, 2), z + size[2] / 2), yaw_rotation(rng.normal(0, 0.3)))
        z += size[2]
        half = np.maximum(half, size[:2] / 2)
        top = size
    return mesh, tuple(half * 1.2), [(-top[0] / 3, -top[1] / 3, top[0] / 3, top[1] / 3, z)]


def _pillar(rng, height):
    mesh = Mesh()
    if rng.random() < 0.5:
        s = rng.uniform(0.25, 0.5)
        add_box(mesh, (s, s, height), (0, 0, height / 2))
    else:
        s = rng.uniform(0.12, 0.25)
        add_cylinder(mesh, s, height, (0, 0, height / 2))
    return mesh, (s / 2 + 0.05, s / 2 + 0.05), []


FURNITURE = {
    "table": (lambda rng, H: _table(rng), 3.0, False),
    "round_table": (lambda rng, H: _table(rng, round_top=True), 1.0, False),
    "chair": (lambda rng, H: _chair(rng), 3.0, False),
    "sofa": (lambda rng, H: _sofa(rng), 1.0, True),
    "bed": (lambda rng, H: _bed(rng), 0.7, True),
    "cabinet": (lambda rng, H: _cabinet(rng), 2.0, True),
    "bookshelf": (lambda rng, H: _bookshelf(rng), 1.5, True),
    "lamp": (lambda rng, H: _lamp(rng), 1.0, False),
    "plant": (lambda rng, H: _plant(rng), 1.0, False),
    "radiator": (lambda rng, H: _radiator(rng), 0.7, True),
    "boxes": (lambda rng, H: _boxes(rng), 1.5, False),
    "pillar": (lambda rng, H: _pillar(rng, H), 0.3, False),
}  # name: (builder, relative frequency, placed against a wall)


def add_clutter(mesh: Mesh, rng, size: float, centre, support_z: float) -> None:
    """One small object of about ``size`` metres resting at height ``support_z``."""
    kind = rng.choice(["box", "sphere", "cylinder", "torus", "cone", "slab", "mug", "bottle"])
    yaw = yaw_rotation(rng.uniform(0, 2 * np.pi))
    x, y = centre
    if kind == "box":
        s = size * rng.uniform(0.4, 1.0, 3)
        add_box(mesh, s, (x, y, support_z + s[2] / 2), yaw)
    elif kind == "sphere":
        r = size / 2 * rng.uniform(0.5, 1.0, 3)
        add_ellipsoid(mesh, r, (x, y, support_z + r[2]), yaw)
    elif kind == "cylinder":
        r, h = size / 2 * rng.uniform(0.3, 1.0), size * rng.uniform(0.3, 1.2)
        if rng.random() < 0.3:  # lying on its side
            add_cylinder(
                mesh, r, h, (x, y, support_z + r), yaw @ Rotation.from_euler("x", np.pi / 2).as_matrix()
            )
        else:
            add_cylinder(mesh, r, h, (x, y, support_z + h / 2), yaw)
    elif kind == "torus":
        tube = size * rng.uniform(0.06, 0.15)
        add_torus(mesh, size / 2 - tube, tube, (x, y, support_z + tube), yaw)
    elif kind == "cone":
        r, h = size / 2 * rng.uniform(0.4, 1.0), size * rng.uniform(0.5, 1.2)
        add_cone(mesh, r, h, (x, y, support_z + h / 2), yaw)
    elif kind == "slab":
        s = size * np.array([rng.uniform(0.6, 1.5), rng.uniform(0.6, 1.5), rng.uniform(0.03, 0.1)])
        add_box(mesh, s, (x, y, support_z + s[2] / 2), yaw)
    elif kind == "mug":
        r, h = size * rng.uniform(0.25, 0.4), size * rng.uniform(0.6, 1.0)
        add_cylinder(mesh, r, h, (x, y, support_z + h / 2), yaw)
        handle = yaw @ Rotation.from_euler("x", np.pi / 2).as_matrix()
        add_torus(mesh, h * 0.28, h * 0.06, (x, y, support_z + h / 2) + yaw @ np.array([r, 0, 0]), handle)
    else:  # bottle
        r, h = size * rng.uniform(0.15, 0.3), size * rng.uniform(0.7, 1.3)
        add_cylinder(mesh, r, h * 0.65, (x, y, support_z + h * 0.325), yaw)
        add_cone(mesh, r, h * 0.2, (x, y, support_z + h * 0.75), yaw)
        add_cylinder(mesh, r * 0.35, h * 0.15, (x, y, support_z + h * 0.925), yaw)


def scatter_clutter(mesh: Mesh, rng, surface, count: int, sizes: tuple[float, float], R=None, offset=(0, 0, 0)):
    """Place ``count`` clutter objects on a local support rectangle (x0, y0, x1, y1, z) posed by R, offset."""
    x0, y0, x1, y1, z = surface
    if x1 <= x0 or y1 <= y0:
        return
    R = np.eye(3) if R is None else R
    for _ in range(count):
        size = float(np.exp(rng.uniform(*np.log(sizes))))
        local = Mesh()
        add_clutter(local, rng, size, (0.0, 0.0), 0.0)
        centre = R @ np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), z]) + np.asarray(offset)
        mesh.extend(local, R, centre)
