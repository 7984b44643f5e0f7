"""hdcore.eval.ransac_log: the validation count read from Open3D's debug log, and the exit bound."""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d
import pytest

from hdcore.eval.ransac_log import open3d_debug_log, ransac_hypotheses, ransac_validations
from hdcore.pipelines.registration import RANSAC_CONFIDENCE, RANSAC_SAMPLE


class TestRansacValidations:
    def test_last_reported_count(self):
        log = ["[Open3D DEBUG] RANSAC exits after 17 validations.\n", "x\n[Open3D DEBUG] RANSAC exits after 5 validations."]
        assert ransac_validations(log) == 5

    def test_no_count_is_none(self):
        assert ransac_validations(["nothing here"]) is None

    def test_captures_a_real_open3d_ransac(self):
        rng = np.random.default_rng(0)
        points = rng.uniform(-1, 1, (200, 3))
        source, target = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
        source.points, target.points = o3d.utility.Vector3dVector(points), o3d.utility.Vector3dVector(points + 0.5)
        pairs = o3d.utility.Vector2iVector(np.stack([np.arange(200)] * 2, 1))
        with open3d_debug_log() as log:
            o3d.pipelines.registration.registration_ransac_based_on_correspondence(
                source, target, pairs, 0.05,
                criteria=o3d.pipelines.registration.RANSACConvergenceCriteria(1000, 0.999))
        count = ransac_validations(log)
        assert count is not None and 1 <= count <= 1000


class TestRansacHypotheses:
    @pytest.mark.parametrize("ratio", [0.1, 0.3, 0.9])
    def test_matches_the_closed_form(self, ratio):
        want = math.ceil(math.log(1 - RANSAC_CONFIDENCE) / math.log(1 - ratio**RANSAC_SAMPLE))
        assert ransac_hypotheses(ratio, 10**9) == want

    def test_capped_at_the_budget_and_one_for_all_inliers(self):
        assert ransac_hypotheses(0.0, 1000) == 1000 and ransac_hypotheses(0.001, 1000) == 1000
        assert ransac_hypotheses(1.0, 1000) == 1
