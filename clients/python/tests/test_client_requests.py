"""Tests of hdconv_client._requests: headers, request bodies and argument checks per route."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from hdconv_client import _constants as C
from hdconv_client import _requests, _responses, _wire
from hdconv_client.errors import (
    APIResponseError,
)
from hdconv_client.types import EssentialPair, RegistrationPair


class TestDefaultHeaders:
    def test_api_key_sent_as_bearer_and_x_api_key(self):
        headers = _requests.default_headers("secret")
        assert headers["Authorization"] == "Bearer secret"
        assert headers[C.API_KEY_HEADER] == "secret"

    def test_no_auth_headers_without_key(self):
        headers = _requests.default_headers(None)
        assert "Authorization" not in headers and C.API_KEY_HEADER not in headers

    def test_empty_key_rejected(self):
        with pytest.raises(ValueError, match="api_key"):
            _requests.default_headers("")


class TestBuildRegistrationCorrespondences:
    def test_body_carries_encoded_arrays_and_omits_unset_options(self):
        source = np.arange(6, dtype=np.float64).reshape(2, 3)
        spec = _requests.build_registration_correspondences(RegistrationPair(source, source + 1, 0.05), "base64")
        assert (spec.method, spec.path) == ("POST", "/v1/registration/correspondences")
        assert set(spec.json) == {"source", "target", "voxel_size", "array_encoding"}
        assert spec.json["array_encoding"] == "base64"
        np.testing.assert_array_equal(_wire.decode_array(spec.json["target"], "target"), source + 1)

    def test_list_encoding_does_not_ask_for_base64(self):
        pair = RegistrationPair([[0, 0, 0]], [[1, 1, 1]], 0.1, estimator="ransac", threshold=0.3)
        body = _requests.build_registration_correspondences(pair, "list").json
        assert body == {
            "source": [[0.0, 0.0, 0.0]],
            "target": [[1.0, 1.0, 1.0]],
            "voxel_size": 0.1,
            "estimator": "ransac",
            "threshold": 0.3,
        }

    def test_body_is_json_serializable(self):
        pair = RegistrationPair(np.zeros((3, 3), np.float32), np.ones((3, 3), np.float32), 0.05)
        json.dumps(_requests.build_registration_correspondences(pair, "base64").json)


class TestBuildBatch:
    def test_items_are_single_pair_bodies_in_order(self):
        pairs = [RegistrationPair(np.full((2, 3), i, float), np.zeros((2, 3)), 0.05) for i in range(3)]
        body = _requests.build_batch(_requests.REGISTRATION_BATCH, pairs, "list").json
        assert [item["source"][0][0] for item in body["items"]] == [0.0, 1.0, 2.0]

    def test_dict_items_are_validated(self):
        with pytest.raises(ValueError, match="voxel_size"):
            _requests.build_batch(
                _requests.REGISTRATION_BATCH, [{"source": [[0, 0, 0]], "target": [[0, 0, 0]], "voxel_size": -1}], "list"
            )

    def test_unknown_dict_field_rejected(self):
        with pytest.raises(ValueError, match="pairs"):
            _requests.build_batch(
                _requests.ESSENTIAL_BATCH, [{"points1": [[0, 0]], "points2": [[0, 0]], "K": np.eye(3)}], "list"
            )

    def test_result_count_mismatch_is_a_response_error(self):
        spec = _requests.build_batch(
            _requests.ESSENTIAL_BATCH, [EssentialPair([[0, 0]], [[1, 1]], np.eye(3))] * 2, "list"
        )
        item = {"essential": None, "rotation": None, "translation": None, "num_inliers": 0}
        with pytest.raises(APIResponseError, match="1 results for 2 items"):
            _responses.handle_response(spec, 200, httpx.Headers(), json.dumps({"results": [item]}).encode())


class TestBuildEssentialImages:
    def test_multipart_fields_and_params_json(self):
        K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        spec = _requests.build_essential_images(
            ("a.png", b"\x89PNG...", "image/png"),
            ("b.jpg", b"\xff\xd8\xff...", "image/jpeg"),
            K1=K,
            K2=None,
            dist1=[0.1, 0, 0, 0],
            dist2=None,
            max_features=2000,
            estimator=None,
            threshold=None,
            model=None,
            encoding="base64",
        )
        assert set(spec.files) == {"image1", "image2"}
        params = json.loads(spec.data["params"])
        assert params == {
            "K1": K.tolist(),
            "dist1": [0.1, 0.0, 0.0, 0.0],
            "max_features": 2000,
            "array_encoding": "base64",
        }

    @pytest.mark.parametrize("max_features", [0, -5, 2.5, True])
    def test_bad_max_features(self, max_features):
        with pytest.raises(ValueError, match="max_features"):
            _requests.build_essential_images(
                ("a.png", b"", "image/png"),
                ("b.png", b"", "image/png"),
                K1=np.eye(3),
                K2=None,
                dist1=None,
                dist2=None,
                max_features=max_features,
                estimator=None,
                threshold=None,
                model=None,
                encoding="list",
            )


    def test_matcher_options_are_sent_when_set(self):
        spec = _requests.build_essential_images(
            ("a.png", b"", "image/png"), ("b.png", b"", "image/png"), K1=np.eye(3), K2=None, dist1=None,
            dist2=None, max_features=8000, estimator=None, threshold=None, model=None, encoding="list",
            matcher="nn", ratio=0.9, contrast_threshold=0.01, descriptor="rootsift",
        )
        params = json.loads(spec.data["params"])
        assert (params["matcher"], params["ratio"], params["contrast_threshold"]) == ("nn", 0.9, 0.01)
        assert params["descriptor"] == "rootsift"
        assert "estimator" not in params  # the server's default (poselib_prosac) applies

    @pytest.mark.parametrize("options, field", [
        ({"ratio": 0.0}, "ratio"), ({"ratio": 1.5}, "ratio"), ({"ratio": "x"}, "ratio"),
        ({"contrast_threshold": -1.0}, "contrast_threshold"), ({"matcher": 3}, "matcher"),
        ({"descriptor": True}, "descriptor"),
    ])
    def test_bad_matcher_options(self, options, field):
        with pytest.raises(ValueError, match=field):
            _requests.build_essential_images(
                ("a.png", b"", "image/png"), ("b.png", b"", "image/png"), K1=np.eye(3), K2=None, dist1=None,
                dist2=None, max_features=None, estimator=None, threshold=None, model=None, encoding="list",
                **options,
            )


class TestBuildRegistrationPointclouds:
    def test_options_sent_only_when_set(self):
        cloud = np.zeros((5, 3))
        spec = _requests.build_registration_pointclouds(
            cloud,
            cloud,
            voxel_size=0.1,
            estimator=None,
            refine="none",
            model=None,
            encoding="list",
            mutual=True,
        )
        assert set(spec.json) == {"source", "target", "voxel_size", "refine", "mutual"}

    def test_mutual_must_be_bool(self):
        with pytest.raises(ValueError, match="mutual"):
            _requests.build_registration_pointclouds(
                np.zeros((5, 3)),
                np.zeros((5, 3)),
                voxel_size=0.1,
                estimator=None,
                refine=None,
                model=None,
                encoding="list",
                mutual="yes",
            )


class TestBuildSubspaceDetect:
    def test_kind_must_be_line_or_plane(self):
        with pytest.raises(ValueError, match="kind"):
            _requests.build_subspace_detect(
                np.zeros((5, 4)), kind="circle", threshold=None, model=None, encoding="list"
            )

    def test_points_need_two_columns(self):
        with pytest.raises(ValueError, match="points"):
            _requests.build_subspace_detect(
                np.zeros((5, 1)), kind="line", threshold=None, model=None, encoding="list"
            )
