"""Essential-matrix training: samples carry their geometry, the batch target maps matches to voxels, and the
essential-matrix loss against the closed-form E of noise-free matches (hdcore.training.essential / losses)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from hdcore.checkpoints import load_checkpoint
from hdcore.geometry.epipolar import essential_from_pose, symmetric_epipolar_distance
from hdcore.geometry.rigid import random_rotation
from hdcore.inference import prepare_batch
from hdcore.training import essential
from hdcore.training.correspondence import correspondence_batches, epipolar_target, fit, voxel_labels
from hdcore.training.essential import (
    default_architecture,
    essential_sample,
    load_training_pairs,
    split_validation,
    stored_keypoint_changes,
)
from hdcore.training.loop import TrainConfig
from hdcore.training.losses import BceWithEssentialLoss, EpipolarTarget, balanced_bce, essential_matrix_loss


def _pair(n=400, inlier_fraction=0.6, seed=0):
    """Matches of random 3-D points seen by two cameras; the outliers' second points are random."""
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    t = rng.normal(size=3)
    t /= np.linalg.norm(t)
    X = rng.uniform(-1, 1, (n, 3)) + [0, 0, 4]
    x1 = X[:, :2] / X[:, 2:]
    Y = X @ R.T + t
    x2 = Y[:, :2] / Y[:, 2:]
    labels = rng.random(n) < inlier_fraction
    x2[~labels] = rng.uniform(-0.5, 0.5, ((~labels).sum(), 2))
    return SimpleNamespace(x1=x1, x2=x2, labels=labels, R=R, t=t)


def _target(pair):
    """A one-pair target where every match is its own voxel (voxel_index = identity)."""
    n = len(pair.labels)
    E = essential_from_pose(pair.R, pair.t)
    return EpipolarTarget(torch.as_tensor(pair.labels, dtype=torch.float32), [torch.arange(n)],
                          [torch.as_tensor(pair.x1)], [torch.as_tensor(pair.x2)], [torch.as_tensor(E)])


class TestEssentialMatrixLoss:
    def test_zero_when_only_the_true_matches_weigh(self):
        pair = _pair()
        logits = torch.where(torch.as_tensor(pair.labels), 5.0, -5.0)
        assert essential_matrix_loss(logits, _target(pair)).item() < 1e-10

    def test_large_when_outliers_weigh_as_much_as_inliers(self):
        pair = _pair(inlier_fraction=0.5)
        assert essential_matrix_loss(torch.full((len(pair.labels),), 5.0), _target(pair)).item() > 0.05

    def test_sign_of_E_does_not_matter(self):
        pair = _pair()
        logits = torch.where(torch.as_tensor(pair.labels), 5.0, -5.0)
        target = _target(pair)
        flipped = EpipolarTarget(target.labels, target.voxel_index, target.x1, target.x2, [-target.E[0]])
        assert essential_matrix_loss(logits, flipped).item() < 1e-10

    def test_gradient_lowers_the_outliers_weights(self):
        pair = _pair(inlier_fraction=0.7, seed=3)
        logits = torch.full((len(pair.labels),), 0.5, requires_grad=True)
        essential_matrix_loss(logits, _target(pair)).backward()
        grad = logits.grad.numpy()
        assert np.all(np.isfinite(grad))
        # Descent direction -grad: raises inliers' logits and lowers outliers' on average.
        assert grad[~pair.labels].mean() > 0 > grad[pair.labels].mean()

    def test_pairs_with_fewer_than_eight_weighted_matches_are_skipped(self):
        pair = _pair()
        logits = torch.full((len(pair.labels),), -3.0, requires_grad=True)
        logits.data[:5] = 3.0
        loss = essential_matrix_loss(logits, _target(pair))
        assert loss.item() == 0.0
        loss.backward()  # still a graph: the training step does not special-case it
        assert torch.count_nonzero(logits.grad) == 0

    def test_combined_loss_adds_the_weighted_terms(self):
        pair = _pair(inlier_fraction=0.5)
        logits = torch.linspace(-2, 2, len(pair.labels))
        target = _target(pair)
        expected = balanced_bce(logits, target.labels) + 0.3 * essential_matrix_loss(logits, target)
        assert torch.allclose(BceWithEssentialLoss(0.3)(logits, target), expected)


class TestSamplesAndBatches:
    def test_swapped_sample_carries_the_transposed_E(self):
        pair = _pair(n=300)
        swaps = 0
        for seed in range(8):
            sample = essential_sample(pair, np.random.default_rng(seed), max_matches=200)
            x1, x2, E = sample.epipolar
            assert len(x1) == len(sample.labels) == 200
            d = symmetric_epipolar_distance(x1[sample.labels], x2[sample.labels], E)
            assert d.max() < 1e-20
            swaps += not np.allclose(E, essential_from_pose(pair.R, pair.t))
        assert 0 < swaps < 8

    def test_a_swap_negates_the_keypoint_changes_and_keeps_them_with_their_rows(self):
        pair = _pair(n=300)
        rng = np.random.default_rng(5)
        K = np.diag([500.0, 500.0, 1.0])
        pair = SimpleNamespace(**vars(pair), name="p", K1=K, K2=K, ratios=rng.uniform(0, 1, 300).astype(np.float32),
                               rotations=rng.uniform(-np.pi, np.pi, 300).astype(np.float32),
                               log_scales=rng.normal(0, 0.5, 300).astype(np.float32))
        # the feature row of each match, found again by its coordinates after subsampling and swapping
        changes = stored_keypoint_changes(pair)
        by_point = {tuple(np.round(np.concatenate([a, b]), 9)): (r, s) for a, b, r, s in
                    zip(pair.x1, pair.x2, changes.rotations, changes.log_scales, strict=True)}
        swaps = 0
        for seed in range(8):
            sample = essential_sample(pair, np.random.default_rng(seed), max_matches=200, with_ratios=True,
                                      with_changes=True)
            x1, x2, E = sample.epipolar
            swapped = not np.allclose(E, essential_from_pose(pair.R, pair.t))
            swaps += swapped
            features = sample.network_input.features
            assert features.shape == (200, 8)
            for row in range(0, 200, 37):
                key = tuple(np.round(np.concatenate([x2[row], x1[row]] if swapped else [x1[row], x2[row]]), 9))
                rotation, log_scale = by_point[key]
                sign = -1.0 if swapped else 1.0
                np.testing.assert_allclose(features[row, 5:7], [np.cos(rotation), sign * np.sin(rotation)], atol=1e-6)
                np.testing.assert_allclose(features[row, 7], sign * np.clip(log_scale, -3, 3), atol=1e-6)
        assert 0 < swaps < 8
        legacy = SimpleNamespace(**{**vars(pair), "rotations": None, "log_scales": None})
        with pytest.raises(ValueError, match="no keypoint orientations"):
            essential_sample(legacy, None, with_ratios=True, with_changes=True)

    def test_voxel_index_points_each_match_at_its_voxel_in_the_batch(self):
        pairs = [_pair(n=150, seed=s) for s in range(3)]
        samples = [essential_sample(p, None) for p in pairs]
        x, voxels = prepare_batch([s.network_input for s in samples])
        labels = voxel_labels([s.labels for s in samples], voxels)
        target = epipolar_target(samples, voxels, labels)
        rows = x.coordinates.shape[0]
        assert rows == sum(v.coordinates.shape[0] for v in voxels)
        for b, (sample, index) in enumerate(zip(samples, target.voxel_index, strict=False)):
            assert index.min() >= 0 and index.max() < rows
            assert torch.all(x.coordinates[index, 0] == b)  # the batch column of each match's voxel
            assert torch.all(labels[index][torch.as_tensor(sample.labels)] == 1)

    def test_batches_give_an_epipolar_target_on_request(self):
        pairs = [_pair(n=120, seed=s) for s in range(4)]
        plain = correspondence_batches(pairs, essential_sample, 2, seed=0)
        epipolar = correspondence_batches(pairs, essential_sample, 2, seed=0, epipolar=True)
        x, labels = plain(5, 0)
        x_e, target = epipolar(5, 0)
        assert torch.equal(x.coordinates, x_e.coordinates) and torch.equal(labels, target.labels)
        assert len(target.E) == 2


def test_training_data_is_the_split_followed_by_its_chunks(tmp_path, monkeypatch):
    loaded = []
    monkeypatch.setattr(essential, "_load", lambda path: loaded.append(path.name) or [path.name])
    for name in ("train.npz", "train_01700.npz", "train_01000.npz", "test.npz", "train_summary.json"):
        (tmp_path / name).write_text("")
    assert load_training_pairs(tmp_path) == ["train.npz", "train_01000.npz", "train_01700.npz"]


@pytest.mark.parametrize("count, asked, held_out", [(8, 40, 1), (1000, 40, 40), (960, 200, 120), (2400, 200, 200)])
def test_validation_is_the_last_pairs(count, asked, held_out):
    train, val = split_validation(list(range(count)), asked)
    assert len(val) == held_out and val == list(range(count - held_out, count)) and len(train) + held_out == count


def test_validation_needs_a_pair():
    with pytest.raises(ValueError, match="held_out"):
        split_validation(list(range(10)), 0)


def test_fine_tuning_with_the_essential_loss_starts_from_the_given_weights(tmp_path):
    architecture = {**default_architecture("ours"), "channels": [8, 8], "context_blocks": 1}
    pairs = [_pair(n=120, seed=s) for s in range(3)]
    val = [essential_sample(p, None) for p in pairs[:1]]

    def run(name, lr=1e-3, **extra):
        return fit(task="essential", name=name, dimension=4, architecture=architecture, train_pairs=pairs,
                   val_samples=val, make_sample=essential_sample, data_description="test pairs",
                   config=TrainConfig(steps=2, lr=lr, steps_per_epoch=2, seed=0), batch_size=2, method="ours",
                   out=tmp_path / name, checkpoints=tmp_path / "ckpt", **extra)

    first = run("first")
    # Zero learning rate: the fine-tuned net must equal its start exactly (weights loaded, then untouched).
    second = run("second", lr=0.0, init=str(first), essential_weight=0.5)
    a, b = load_checkpoint(first), load_checkpoint(second)
    for (name, p), q in zip(a.predictor.model.state_dict().items(), b.predictor.model.state_dict().values(), strict=False):
        if "running" not in name and "num_batches" not in name:  # batch-norm statistics move without lr
            assert torch.equal(p, q), name
    assert "essential-matrix loss" in b.meta["training"]["loss"] and b.meta["training"]["init"] == str(first)

    with pytest.raises(ValueError, match="architecture"):
        fit(task="essential", name="third", dimension=4, architecture={**architecture, "channels": [8, 16]},
            train_pairs=pairs, val_samples=val, make_sample=essential_sample, data_description="test pairs",
            config=TrainConfig(steps=1, lr=0.0, steps_per_epoch=1, seed=0), batch_size=2, method="ours",
            out=tmp_path / "third", checkpoints=tmp_path / "ckpt", init=str(first))


@pytest.mark.parametrize(("method", "regions"), [("ours-sc-hybrid", ("cube", "cube", "cross", "cross")),
                                                  ("ours-sc-hybrid1", ("cube", "cross", "cross", "cross"))])
def test_hybrid_net_keeps_its_level_regions_through_a_checkpoint(tmp_path, method, regions):
    architecture = {**default_architecture(method), "channels": [8, 8, 8, 8]}
    assert architecture["level_regions"] == list(regions)
    pairs = [_pair(n=120, seed=s) for s in range(2)]
    path = fit(task="essential", name="hybrid", dimension=4, architecture=architecture, train_pairs=pairs,
               val_samples=[essential_sample(pairs[0], None)], make_sample=essential_sample,
               data_description="test pairs", config=TrainConfig(steps=1, steps_per_epoch=1, seed=0), batch_size=2,
               method=method, out=tmp_path / "run", checkpoints=tmp_path / "ckpt")
    loaded = load_checkpoint(path)
    assert loaded.predictor.model.config.level_regions == regions
    assert loaded.meta["kernel"]["level_regions"] == list(regions)
    assert "level_regions" not in default_architecture("ours-sc")
