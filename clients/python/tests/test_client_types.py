"""Tests of hdconv_client.types: request validation at the boundary and results as plain JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hdconv_client.types import (
    EssentialPair,
    RegistrationPair,
    RegistrationResult,
    Subspace,
    SubspaceResult,
    as_distortion,
    as_points,
)


class TestAsPoints:
    def test_float32_stays_float32_and_integers_become_float64(self):
        assert as_points(np.zeros((2, 3), np.float32), "x", 3).dtype == np.float32
        assert as_points([[1, 2, 3]], "x", 3).dtype == np.float64

    @pytest.mark.parametrize(
        ("value", "match"),
        [
            (np.zeros((4, 2)), r"x must have shape \[N, 3\], got shape \(4, 2\)"),
            (np.zeros(3), r"x must have shape \[N, 3\]"),
            ([[0, 0, np.nan]], "x must be finite"),
            ([[0, 0, np.inf]], "x must be finite"),
            ([["a", "b", "c"]], "x must hold real numbers"),
            ([[1, 2, 3], [1, 2]], "x must be an array"),
            (np.zeros((2, 3), bool), "x must hold real numbers"),
        ],
    )
    def test_bad_values_raise_naming_argument(self, value, match):
        with pytest.raises(ValueError, match=match):
            as_points(value, "x", 3)

    def test_any_dimension_with_minimum(self):
        assert as_points(np.zeros((5, 32)), "points", min_dimension=2).shape == (5, 32)
        with pytest.raises(ValueError, match="points must have at least 2 columns"):
            as_points(np.zeros((5, 1)), "points", min_dimension=2)


class TestAsDistortion:
    @pytest.mark.parametrize("length", [4, 5, 8, 12, 14])
    def test_opencv_lengths_accepted(self, length):
        assert as_distortion(np.zeros(length), "dist1").shape == (length,)

    @pytest.mark.parametrize("length", [1, 3, 6, 9])
    def test_other_lengths_rejected(self, length):
        with pytest.raises(ValueError, match="dist1 must have 4, 5, 8, 12 or 14"):
            as_distortion(np.zeros(length), "dist1")


class TestRegistrationPair:
    def test_mismatched_rows_rejected(self):
        with pytest.raises(ValueError, match="source and target must have the same number of rows"):
            RegistrationPair(np.zeros((3, 3)), np.zeros((4, 3)), 0.05)

    @pytest.mark.parametrize("voxel_size", [0, -0.1, float("nan"), float("inf"), "big"])
    def test_voxel_size_must_be_positive(self, voxel_size):
        with pytest.raises(ValueError, match="voxel_size"):
            RegistrationPair(np.zeros((3, 3)), np.zeros((3, 3)), voxel_size)

    @pytest.mark.parametrize("threshold", [-0.01, 1.01])
    def test_threshold_in_unit_interval(self, threshold):
        with pytest.raises(ValueError, match="threshold"):
            RegistrationPair(np.zeros((3, 3)), np.zeros((3, 3)), 0.05, threshold=threshold)

    def test_is_frozen(self):
        pair = RegistrationPair(np.zeros((3, 3)), np.zeros((3, 3)), 0.05)
        with pytest.raises(AttributeError):
            pair.voxel_size = 1.0


class TestEssentialPair:
    def test_bad_camera_matrix_named(self):
        with pytest.raises(ValueError, match=r"K2 must have shape \[3, 3\]"):
            EssentialPair(np.zeros((8, 2)), np.zeros((8, 2)), np.eye(3), K2=np.eye(4))

    def test_mismatched_rows_rejected(self):
        with pytest.raises(ValueError, match="points1 and points2"):
            EssentialPair(np.zeros((8, 2)), np.zeros((7, 2)), np.eye(3))

    def test_estimator_must_be_string(self):
        with pytest.raises(ValueError, match="estimator"):
            EssentialPair(np.zeros((8, 2)), np.zeros((8, 2)), np.eye(3), estimator=3)

    @pytest.mark.parametrize("field, value, message", [
        *[("min_confident", value, "min_confident must be an integer >= 0") for value in (-1, 2.0, True, "3")],
        *[("confident_search", value, "confident_search must be a bool") for value in (1, 0, "true", 2.5)],
    ])
    def test_gate_options_are_checked(self, field, value, message):
        with pytest.raises(ValueError, match=message):
            EssentialPair(np.zeros((8, 2)), np.zeros((8, 2)), np.eye(3), **{field: value})

    @pytest.mark.parametrize("field, given, sent", [
        ("min_confident", np.int64(3), 3), ("min_confident", 0, 0),
        ("confident_search", np.bool_(True), True), ("confident_search", False, False),
    ])
    def test_gate_options_are_sent_only_when_given_as_json_types(self, field, given, sent):
        from hdconv_client import _requests

        pair = EssentialPair(np.zeros((8, 2)), np.zeros((8, 2)), np.eye(3))
        assert field not in _requests.build_essential_correspondences(pair, "list").json
        pair = EssentialPair(np.zeros((8, 2)), np.zeros((8, 2)), np.eye(3), **{field: given})
        value = _requests.build_essential_correspondences(pair, "list").json[field]
        assert value == sent and type(value) is type(sent)


class TestToDict:
    def test_registration_result_is_json_ready_and_round_trips(self):
        T = np.eye(4)
        T[0, 3] = 0.25
        result = RegistrationResult(
            transform=T,
            num_inliers=2,
            inliers=np.array([0, 2]),
            inlier_probability=np.array([0.9, 0.1, 0.8], np.float32),
            model="reg",
            timing_ms={"total": 1.0},
            extra={"estimator": "procrustes"},
        )
        data = json.loads(json.dumps(result.to_dict()))
        assert data["transform"][0][3] == 0.25 and data["inliers"] == [0, 2]
        assert data["estimator"] == "procrustes" and "extra" not in data
        np.testing.assert_allclose(data["inlier_probability"], [0.9, 0.1, 0.8], rtol=1e-7)

    def test_nested_subspace_becomes_dict(self):
        result = SubspaceResult(
            inlier_probability=np.array([1.0]),
            inliers=np.array([0]),
            num_inliers=1,
            subspace=Subspace(origin=np.zeros(2), basis=np.array([[1.0, 0.0]])),
        )
        assert result.to_dict()["subspace"] == {"origin": [0.0, 0.0], "basis": [[1.0, 0.0]]}
