"""Seeded synthetic data: every sample is a pure function of its seed (``hdconv data ...`` writes the sets).

- subspace.py: DESIGN.md's line / plane spec.
- 3D registration: meshes.py (primitives) -> furniture.py -> rooms.py (scenes); scans.py (the virtual depth
  camera) with noise.py; scan_pairs.py (two scans + ground truth); labels.py (inlier labels, overlap);
  registration.py (FPFH correspondence pairs, splits); registration_io.py (npz files).
- essential matrices: cameras.py (pinhole cameras, ray casting); textures.py; image_scene.py (the scene container,
  primitives) -> scene_kinds.py (landmark, street, indoor, objects); shading.py; noise.py (camera response);
  image_pairs.py (render_pair); labels.py (epipolar labels); essential.py (SIFT match pairs, splits, real pairs);
  essential_io.py (npz files).
- sequence.py: orbiting image sequences with known poses, from the image-pair pieces.
"""
