"""Training samples of the 6-D registration network (hdcore.training.registration)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from hdcore.geometry.consistency import length_consistency
from hdcore.geometry.rigid import random_rotation
from hdcore.inference import Predictor
from hdcore.models import build_model
from hdcore.training.registration import (
    FEATURES,
    MAX_TRAIN_CORRESPONDENCES,
    MIN_TRAIN_CORRESPONDENCES,
    calibrate_registration,
    default_architecture,
    registration_sample,
)


def _pair(n=6000, voxel=0.05, seed=0):
    rng = np.random.default_rng(seed)
    source = rng.uniform(-2, 2, (n, 3))
    R, t = random_rotation(rng), rng.normal(size=3)
    target = source @ R.T + t
    labels = rng.random(n) < 0.1
    outliers = np.flatnonzero(~labels)
    target[outliers] = rng.uniform(-2, 2, (len(outliers), 3))
    return SimpleNamespace(source=source, target=target, labels=labels, voxel_size=voxel, R=R, t=t)


def test_training_samples_vary_in_size_within_bounds():
    pair, rng = _pair(), np.random.default_rng(1)
    sizes = [len(registration_sample(pair, rng).labels) for _ in range(40)]
    assert min(sizes) >= MIN_TRAIN_CORRESPONDENCES and max(sizes) <= MAX_TRAIN_CORRESPONDENCES
    assert max(sizes) / min(sizes) > 3  # log-uniform over a 10x range: both small and large inputs occur


def test_augmented_inliers_still_lie_on_one_rigid_motion():
    # Independent rotations of the two scans change (R, t) but keep every inlier on a single 3-D "plane".
    pair = _pair()
    sample = registration_sample(pair, np.random.default_rng(2))
    points = np.asarray(sample.network_input.grid_points) * pair.voxel_size
    x, y = points[sample.labels, :3], points[sample.labels, 3:]
    xc, yc = x - x.mean(0), y - y.mean(0)
    u, _, vt = np.linalg.svd(xc.T @ yc)
    R = (u @ vt).T
    assert np.linalg.det(R) > 0
    assert np.abs(xc @ R.T - yc).max() < 1e-6


def test_validation_samples_are_the_pair_as_stored():
    pair = _pair(n=700)
    sample = registration_sample(pair, None)
    assert np.array_equal(sample.labels, pair.labels)
    assert np.allclose(np.asarray(sample.network_input.grid_points)[:, :3] * pair.voxel_size, pair.source)


def test_consistency_features_are_computed_on_the_subsampled_rotated_correspondences():
    # What the network trains on must be what the service computes from what a client sends: the counts of the
    # correspondences that remain after subsampling, in the augmented frames.
    pair = _pair(n=3000)
    features = FEATURES["coords+consistency"]
    sample = registration_sample(pair, np.random.default_rng(5), features=features)
    points = np.asarray(sample.network_input.grid_points) * pair.voxel_size
    counts, spectral = length_consistency(points[:, :3], points[:, 3:], features["length_consistency_voxels"]
                                          * pair.voxel_size, spectral_iterations=features["spectral_iterations"])
    assert sample.network_input.features.shape == (len(sample.labels), 4)
    np.testing.assert_allclose(sample.network_input.features[:, 1], np.log1p(counts), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(sample.network_input.features[:, 3], spectral, rtol=1e-4, atol=1e-4)
    assert default_architecture("ours-cross", "coords+consistency")["in_channels"] == 4
    assert default_architecture("ours-cross")["in_channels"] == 1


def test_calibration_folds_into_the_head_and_reports_before_and_after():
    # An untrained small net: calibration must make its probabilities match the 10 % inlier rate on average,
    # and the returned parameters must be exactly what the head now applies.
    torch.manual_seed(0)
    architecture = {**default_architecture("ours-cross"), "channels": [8, 8]}
    model = build_model(architecture)
    predictor = Predictor(model, task="registration", dimension=6, in_channels=1)
    pairs = [_pair(n=800, seed=s) for s in (3, 4)]
    samples = [registration_sample(p, None) for p in pairs]
    before = [predictor.point_logits([s.network_input])[0] for s in samples]
    result = calibrate_registration(predictor, pairs)
    after = [predictor.point_logits([s.network_input])[0] for s in samples]
    for z0, z1 in zip(before, after, strict=True):
        np.testing.assert_allclose(z1, z0 / result["temperature"] + result["shift"], atol=1e-4)
    assert result["ece_after"] <= result["ece_before"] + 1e-9
    assert 0.0 < result["threshold"] < 1.0
    mean_probability = np.mean(1 / (1 + np.exp(-np.concatenate(after))))
    assert abs(mean_probability - np.mean(np.concatenate([p.labels for p in pairs]))) < 0.03
