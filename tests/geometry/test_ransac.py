"""hdcore.geometry.ransac: the numpy RANSAC against known transforms and Open3D's RANSAC on the same correspondences."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.geometry.errors import rotation_error_deg, translation_error
from hdcore.geometry.estimators.open3d_registration import ransac as open3d_ransac
from hdcore.geometry.ransac import ransac_rigid
from tests.geometry.test_rigid import _contaminated


class TestRansacRigid:
    @pytest.mark.parametrize("seed", range(3))
    def test_recovers_the_transform_through_outliers_as_open3d_does(self, seed):
        T, source, target, _ = _contaminated(seed, 1000, 0.85)
        for estimate in (ransac_rigid(source, target, 0.03, 20_000, 0.999, seed=seed),
                         open3d_ransac(source, target, 0.03, 20_000, 0.999, seed=seed)):
            assert rotation_error_deg(estimate[:3, :3], T[:3, :3]) < 1.0
            assert translation_error(estimate[:3, 3], T[:3, 3]) < 0.02

    def test_seeded_calls_are_reproducible_and_leave_global_generators_alone(self):
        _, source, target, _ = _contaminated(4, 500, 0.9)
        state = np.random.get_state()[1].copy()
        first = ransac_rigid(source, target, 0.03, 3000, 0.999, seed=11)
        np.testing.assert_array_equal(first, ransac_rigid(source, target, 0.03, 3000, 0.999, seed=11))
        np.testing.assert_array_equal(np.random.get_state()[1], state)

    def test_clean_input_exits_early_by_the_confidence_bound(self):
        T, source, target, _ = _contaminated(5, 300, 0.0)
        rng = np.random.default_rng(0)
        # a billion hypotheses allowed: only the early exit lets this return
        estimate = ransac_rigid(source, target, 0.03, 10**9, 0.999, seed=rng)
        assert rotation_error_deg(estimate[:3, :3], T[:3, :3]) < 0.5
        reference = np.random.default_rng(0)
        reference.choice(300, 256, replace=False)
        reference.integers(0, 300, (512, 3))
        # one block of 512 hypotheses was drawn, no more: the generators agree afterwards
        assert rng.integers(1 << 30) == reference.integers(1 << 30)

    def test_too_few_or_inconsistent_pairs_give_none(self):
        assert ransac_rigid(np.zeros((2, 3)), np.zeros((2, 3)), 0.03, 100, 0.999, seed=0) is None
        rng = np.random.default_rng(1)
        source = rng.uniform(-1, 1, (50, 3))
        # the targets are the sources scaled by 3: every edge fails the 0.9 edge-length checker
        assert ransac_rigid(source, 3.0 * source, 0.03, 2000, 0.999, seed=0) is None


