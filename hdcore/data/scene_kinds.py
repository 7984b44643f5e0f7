"""The four procedural scene kinds of the image pairs, each with its own camera-pair sampler.

- ``landmark`` (YFCC-like: a building cluster with towers and domes on terrain, photographed from viewpoints 3-35
  degrees apart around it);
- ``street`` (facades with windows along a street, forward and sideways walking motion);
- ``indoor`` (a room with furniture, posters and people; forward / sideways / mixed motion of 0.3-1.5 m);
- ``objects`` (boxes, spheres and cylinders on a textured floor, orbiting cameras);

drawn with probabilities ``SCENE_WEIGHTS`` (mostly outdoor, as YFCC100M). Each builder ``SCENE_BUILDERS[kind](rng)``
returns ``(scene, cameras)`` where ``cameras(rng)`` draws two ``(center, R_cw)`` poses. The orbiting kinds
(``ORBIT_KINDS``) also take ``cameras(rng, delta_deg=a)``: the second camera ``a`` degrees of azimuth from the first
around the scene's centre (wide pairs, ``hdcore.data.image_pairs.render_pair(wide=True)``).
"""

from __future__ import annotations

import numpy as np

from hdcore.data.cameras import look_at, rotate_camera
from hdcore.data.image_scene import (
    Scene,
    add_textured_box,
    add_tree,
    box_mesh,
    cylinder_mesh,
    sphere_mesh,
    sun_direction,
    terrain_mesh,
    tree_prototype,
    yaw_matrix,
)
from hdcore.data.textures import (
    KIND_FBM,
    KIND_MARBLE,
    KIND_SPOTS,
    KIND_TILES,
    facade_material,
    make_material,
    random_material,
)

__all__ = ["ORBIT_KINDS", "SCENE_BUILDERS", "SCENE_KINDS", "SCENE_WEIGHTS", "indoor_scene", "landmark_scene",
           "objects_scene", "street_scene"]


SCENE_KINDS = ("landmark", "street", "indoor", "objects")
SCENE_WEIGHTS = (0.45, 0.25, 0.18, 0.12)  # mostly YFCC-like outdoor photos
ORBIT_KINDS = ("landmark", "objects")  # kinds whose cameras orbit a centre: cameras(rng, delta_deg=...) works


def landmark_scene(rng):
    """A building with towers and annexes on terrain amid a city of repeated designs and trees; orbiting cameras."""
    ground_mesh, height = terrain_mesh(rng, 250.0, rng.uniform(0.0, 3.0))
    scene = Scene(light=sun_direction(rng), ground=height, transients=(0, 9), transient_scale=1.8, movers=(2, 10))
    scene.add(ground_mesh, random_material(rng, 0.25, (KIND_FBM, KIND_SPOTS)), anchor=np.zeros(3))
    w, d, h = rng.uniform(12, 35), rng.uniform(12, 35), rng.uniform(8, 25)
    yaw = rng.uniform(0, 360)
    g0 = height(0.0, 0.0) - 0.5
    facade = facade_material(rng)
    add_textured_box(scene, (w, d, h), (0, 0, g0 + h / 2), yaw, facade)
    if rng.random() < 0.5:
        scene.add(sphere_mesh(0.35 * min(w, d), (0, 0, g0 + h)), random_material(rng, 0.15))
    tower = (rng.uniform(1.5, 4.0), h * rng.uniform(1.1, 1.8), random_material(rng, 0.12))  # identical towers
    corners = np.array([[w, d], [-w, d], [w, -d], [-w, -d]]) / 2 @ yaw_matrix(yaw)[:2, :2].T
    for x, y in corners[rng.permutation(4)[: rng.integers(0, 5)]]:
        scene.add(cylinder_mesh(tower[0], tower[1], (x, y, g0)), tower[2], obstacle=True, anchor=np.array([x, y, g0]))
    for _ in range(rng.integers(0, 4)):  # annexes in the main building's style
        a = rng.uniform(0, 2 * np.pi)
        size = (rng.uniform(5, 15), rng.uniform(5, 15), rng.uniform(4, 0.8 * h))
        add_textured_box(scene, size, (np.cos(a) * w * 0.6, np.sin(a) * d * 0.6, g0 + size[2] / 2), yaw, facade)
    prototypes = [((rng.uniform(8, 25), rng.uniform(8, 25), rng.uniform(6, 35)), facade_material(rng))
                  for _ in range(rng.integers(2, 5))]
    for _ in range(rng.integers(6, 20)):  # surrounding city, a few building designs repeated
        a, r = rng.uniform(0, 2 * np.pi), rng.uniform(90, 160)
        x, y = r * np.cos(a), r * np.sin(a)
        size, material = prototypes[rng.integers(len(prototypes))]
        add_textured_box(scene, size, (x, y, height(x, y) - 0.5 + size[2] / 2), rng.choice([0, 90, 180, 270]) + a, material)
    trees = [tree_prototype(rng) for _ in range(rng.integers(1, 4))]
    for _ in range(rng.integers(4, 20)):
        a, r = rng.uniform(0, 2 * np.pi), rng.uniform(max(w, d) * 0.8, 70)
        x, y = r * np.cos(a), r * np.sin(a)
        add_tree(scene, trees[rng.integers(len(trees))], x, y, height(x, y))

    def cameras(rng, delta_deg=None):
        azimuth, distance = rng.uniform(0, 2 * np.pi), rng.uniform(30, 90)
        delta = np.deg2rad(rng.uniform(3, 35)) * rng.choice([-1, 1])
        if delta_deg is not None:  # a wide pair sets the step; the default one is drawn anyway, so that the
            delta = np.deg2rad(delta_deg)  # rest of the draws (distances, heights, targets) stay the default pair's
        poses = []
        for a, dist in ((azimuth, distance), (azimuth + delta, distance * rng.uniform(0.65, 1.4))):
            x, y = dist * np.cos(a), dist * np.sin(a)
            elevated = rng.random() < 0.2
            center = np.array([x, y, height(x, y) + (rng.uniform(5, 25) if elevated else rng.uniform(1.5, 2.5))])
            target = np.array([0, 0, g0 + rng.uniform(0.3, 0.8) * h]) + rng.normal(0, 3, 3)
            poses.append((center, look_at(center, target, rng.normal(0, 3))))
        return poses

    return scene, cameras


def street_scene(rng):
    """Row houses of a few repeated designs along a street with trees and parked cars; walking cameras."""
    ground_mesh, height = terrain_mesh(rng, 250.0, rng.uniform(0.0, 0.5))
    scene = Scene(light=sun_direction(rng), ground=height, transients=(0, 7), transient_scale=1.8, movers=(2, 10))
    scene.add(ground_mesh, random_material(rng, 0.04, (KIND_FBM, KIND_SPOTS, KIND_TILES)), anchor=np.zeros(3))
    half_width = rng.uniform(6, 14)
    prototypes = [((rng.uniform(6, 20), rng.uniform(10, 20), rng.uniform(6, 30)), facade_material(rng))
                  for _ in range(rng.integers(3, 7))]
    for side in (-1, 1):  # row houses: a few designs repeated along the street
        x = -120.0
        while x < 120:
            (width, depth, h), material = prototypes[rng.integers(len(prototypes))]
            y = side * (half_width + rng.uniform(0, 3) + depth / 2)
            add_textured_box(scene, (width, depth, h), (x + width / 2, y, height(x, y) - 0.5 + h / 2), 90 - 90 * side,
                     material)
            x += width + rng.uniform(0, 4)
    trees = [tree_prototype(rng) for _ in range(rng.integers(1, 3))]
    cars = [random_material(rng, 0.04) for _ in range(rng.integers(1, 4))]
    for _ in range(rng.integers(5, 25)):
        x, y = rng.uniform(-80, 80), rng.choice([-1, 1]) * (half_width - rng.uniform(0.5, 2))
        if rng.random() < 0.5:
            add_tree(scene, trees[rng.integers(len(trees))], x, y, height(x, y))
        else:  # a parked car
            add_textured_box(scene, (4.4, 1.8, 1.5), (x, y * 0.8, height(x, y) + 0.75), rng.choice([0, 180]) + rng.normal(0, 5),
                     cars[rng.integers(len(cars))])

    def cameras(rng):
        center = np.array([rng.uniform(-40, 30), rng.uniform(-0.4, 0.4) * half_width, 0.0])
        center[2] = height(*center[:2]) + rng.uniform(1.4, 2.2)
        yaw = rng.normal(0, 20) if rng.random() < 0.7 else rng.choice([-1, 1]) * rng.uniform(30, 70)
        R1 = rotate_camera(look_at(center, center + [1, 0, 0]), yaw, rng.uniform(-15, 5), rng.normal(0, 2))
        forward = R1[2] * [1, 1, 0] / np.linalg.norm(R1[2][:2])
        lateral = R1[0] * [1, 1, 0] / np.linalg.norm(R1[0][:2])
        center2 = center + forward * rng.uniform(0.5, 8) + lateral * rng.normal(0, 1.5)
        center2[2] = height(*center2[:2]) + rng.uniform(1.4, 2.2)
        R2 = rotate_camera(R1, rng.normal(0, 12), rng.normal(0, 4), rng.normal(0, 2))
        return [(center, R1), (center2, R2)]

    return scene, cameras


def indoor_scene(rng):
    """A room with repeated furniture, objects and posters, lit by a lamp; forward / sideways / mixed motion."""
    W, D, H = rng.uniform(4, 9), rng.uniform(4, 9), rng.uniform(2.5, 3.3)
    scene = Scene(outdoor=False, light=sun_direction(rng), lamp=np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), H - 0.3]),
                   transients=(1, 6), transient_scale=0.6, movers=(2, 7))
    wall = random_material(rng, 0.008, (KIND_FBM, KIND_SPOTS, KIND_MARBLE, KIND_TILES))
    if wall["kind"] == KIND_TILES:
        wall.update(size=(rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.6)), fill=0.05)
    scene.add(box_mesh((W, D, H), (0, 0, H / 2), inward=True), wall)
    floor = (make_material(rng, KIND_TILES, 0.006, size=(rng.uniform(0.3, 0.8),) * 2, fill=0.05)
             if rng.random() < 0.5 else random_material(rng, 0.008))
    scene.add(box_mesh((W - 0.02, D - 0.02, 0.02), (0, 0, 0.01)), floor)
    furniture = [(rng.uniform([0.4, 0.4, 0.4], [1.8, 1.2, 2.0]), random_material(rng, 0.006))
                 for _ in range(rng.integers(1, 4))]
    for _ in range(rng.integers(3, 10)):  # furniture (a few designs, repeated), kept off the cameras' centre
        size, material = furniture[rng.integers(len(furniture))]
        a = rng.uniform(0, 2 * np.pi)
        x, y = np.cos(a) * (W / 2 - 0.8) * rng.uniform(0.6, 1), np.sin(a) * (D / 2 - 0.8) * rng.uniform(0.6, 1)
        add_textured_box(scene, size, (x, y, size[2] / 2), rng.uniform(0, 90), material)
    for _ in range(rng.integers(0, 4)):
        a = rng.uniform(0, 2 * np.pi)
        x, y = np.cos(a) * (W / 2 - 0.6), np.sin(a) * (D / 2 - 0.6)
        if rng.random() < 0.5:
            scene.add(cylinder_mesh(rng.uniform(0.1, 0.35), rng.uniform(0.3, 1.6), (x, y, 0)),
                      random_material(rng, 0.006), obstacle=True)
        else:
            r = rng.uniform(0.1, 0.4)
            scene.add(sphere_mesh(r, (x, y, r + rng.uniform(0, 1.2))), random_material(rng, 0.005), obstacle=True)
    posters = [((rng.uniform(0.4, 1.5), 0.02, rng.uniform(0.4, 1.2)),
                random_material(rng, 0.004, (KIND_SPOTS, KIND_FBM, KIND_MARBLE))) for _ in range(rng.integers(1, 3))]
    for _ in range(rng.integers(2, 9)):  # posters and pictures on the walls, many the same
        size, material = posters[rng.integers(len(posters))]
        wall_index = rng.integers(4)
        along = rng.uniform(-0.35, 0.35) * (W if wall_index < 2 else D)
        z = rng.uniform(1.0, H - 0.4)
        if wall_index < 2:
            center, yaw = (along, (D / 2 - 0.015) * (1 if wall_index == 0 else -1), z), 180.0 * wall_index
        else:
            center, yaw = ((W / 2 - 0.015) * (1 if wall_index == 2 else -1), along, z), 90.0 + 180 * (wall_index - 2)
        add_textured_box(scene, size, center, yaw, material, obstacle=False)

    def cameras(rng):
        center = np.array([rng.uniform(-0.3, 0.3) * W, rng.uniform(-0.3, 0.3) * D, rng.uniform(1.1, 1.8)])
        R1 = rotate_camera(look_at(center, center + [1, 0, 0]), rng.uniform(0, 360), rng.uniform(-25, 5),
                            rng.normal(0, 2))
        motion = rng.choice(["forward", "sideways", "mixed"])
        step = rng.uniform(0.3, 1.5)
        direction = {"forward": R1[2] + rng.normal(0, 0.2, 3), "sideways": R1[0] * rng.choice([-1, 1])
                     + rng.normal(0, 0.2, 3), "mixed": rng.normal(size=3)}[motion]
        center2 = center + step * direction / np.linalg.norm(direction)
        center2 = np.clip(center2, [-W / 2 + 0.3, -D / 2 + 0.3, 0.4], [W / 2 - 0.3, D / 2 - 0.3, H - 0.3])
        yaw = rng.uniform(-35, 35) if motion != "sideways" else -np.sign(direction @ R1[0]) * rng.uniform(0, 35)
        R2 = rotate_camera(R1, yaw, rng.uniform(-10, 10), rng.uniform(-5, 5))
        return [(center, R1), (center2, R2)]

    return scene, cameras


def objects_scene(rng):
    """A few repeated boxes, spheres and cylinders on a textured floor; cameras orbiting the centre."""
    scene = Scene(outdoor=rng.random() < 0.5, light=sun_direction(rng), lamp=np.array([0.0, 0.0, 6.0]), transients=(0, 3),
                   transient_scale=0.5)
    scene.add(box_mesh((40, 40, 0.1), (0, 0, -0.05)), random_material(rng, 0.015, (KIND_FBM, KIND_SPOTS, KIND_TILES)))
    prototypes = [(rng.integers(3), rng.uniform(0.3, 1.5, 3), random_material(rng, 0.012))
                  for _ in range(rng.integers(2, 5))]
    for _ in range(rng.integers(3, 9)):  # a few object designs, repeated
        shape, size, material = prototypes[rng.integers(len(prototypes))]
        x, y = rng.uniform(-1.8, 1.8, 2)
        if shape == 0:
            add_textured_box(scene, size, (x, y, size[2] / 2), rng.uniform(0, 90), material, obstacle=False)
        elif shape == 1:
            r = size[0] / 2
            scene.add(sphere_mesh(r, (x, y, r)), material, anchor=np.array([x, y, r]))
        else:
            scene.add(cylinder_mesh(size[0] / 2.5, size[2], (x, y, 0)), material, anchor=np.array([x, y, 0.0]))

    def cameras(rng, delta_deg=None):
        azimuth, elevation, distance = rng.uniform(0, 2 * np.pi), rng.uniform(15, 50), rng.uniform(3, 8)
        delta = rng.uniform(5, 40) * rng.choice([-1, 1])
        if delta_deg is not None:  # a wide pair sets the step; the default one is drawn anyway, so that the
            delta = delta_deg  # rest of the draws (elevations, distances, targets) stay the default pair's
        poses = []
        for a, e, dist in ((azimuth, elevation, distance),
                           (azimuth + np.deg2rad(delta), elevation + rng.uniform(-10, 10), distance * rng.uniform(0.7, 1.3))):
            e = np.deg2rad(np.clip(e, 5, 65))
            center = dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
            poses.append((center, look_at(center, rng.normal(0, 0.4, 3) + [0, 0, 0.3], rng.normal(0, 3))))
        return poses

    return scene, cameras


SCENE_BUILDERS = {"landmark": landmark_scene, "street": street_scene, "indoor": indoor_scene,
                   "objects": objects_scene}
