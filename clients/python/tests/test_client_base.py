"""Tests of hdconv_client._base: wire encoding, request bodies, response parsing, errors, retry policy."""

from __future__ import annotations

import base64
import json
import random
import struct

import httpx
import numpy as np
import pytest

from hdconv_client import _base
from hdconv_client import _constants as C
from hdconv_client.errors import (
    APIConnectionError,
    APIResponseError,
    APIStatusError,
    APITimeoutError,
    AuthenticationError,
    BadGatewayError,
    BadRequestError,
    GatewayTimeoutError,
    InternalServerError,
    NotFoundError,
    PayloadTooLargeError,
    ServiceUnavailableError,
    UnprocessableEntityError,
)
from hdconv_client.types import EssentialPair, RegistrationPair


def _reply(body: object, status: int = 200) -> _base.Reply:
    return _base.Reply(status, httpx.Headers(), body)


class TestEncodeArray:
    def test_base64_bytes_are_little_endian_c_order(self):
        array = np.array([[1.5, -2.0], [3.25, 4.0]], dtype=np.float32)
        encoded = _base.encode_array(array, "base64")
        # Independent reference: struct's explicit little-endian packing, row by row.
        expected = base64.b64encode(struct.pack("<4f", 1.5, -2.0, 3.25, 4.0)).decode()
        assert encoded == {"dtype": "float32", "shape": [2, 2], "data": expected}

    def test_big_endian_input_is_swapped_to_little_endian(self):
        array = np.array([1.0, 2.0], dtype=">f8")
        encoded = _base.encode_array(array.astype(np.float64), "base64")
        assert base64.b64decode(encoded["data"]) == struct.pack("<2d", 1.0, 2.0)

    def test_float64_round_trip_is_exact(self):
        array = np.random.default_rng(0).normal(size=(17, 3)) * 1e6
        decoded = _base.decode_array(_base.encode_array(array, "base64"), "x", np.float64)
        np.testing.assert_array_equal(decoded, array)

    def test_list_encoding_is_nested_lists(self):
        assert _base.encode_array(np.array([[1.0, 2.0]]), "list") == [[1.0, 2.0]]


class TestDecodeArray:
    def test_decodes_hand_built_base64(self):
        value = {
            "dtype": "float64",
            "shape": [3],
            "data": base64.b64encode(struct.pack("<3d", 1, 2, 3)).decode(),
        }
        np.testing.assert_array_equal(_base.decode_array(value, "x"), [1.0, 2.0, 3.0])

    def test_result_is_writable(self):
        value = {"dtype": "float32", "shape": [1], "data": base64.b64encode(struct.pack("<f", 1)).decode()}
        array = _base.decode_array(value, "x", np.float32)
        array[0] = 5.0
        assert array[0] == 5.0

    def test_nested_lists(self):
        np.testing.assert_array_equal(_base.decode_array([[1, 2], [3, 4]], "x", np.int64), [[1, 2], [3, 4]])

    @pytest.mark.parametrize(
        ("value", "match"),
        [
            ({"dtype": "float16", "shape": [1], "data": "AAA="}, "unsupported encoded dtype 'float16'"),
            (
                {"dtype": "float32", "shape": [2], "data": base64.b64encode(b"\0" * 4).decode()},
                "needs 8 bytes",
            ),
            ({"dtype": "float32", "shape": [1], "data": "not base64!"}, "invalid encoded array"),
            ({"dtype": "float32", "data": "AAAAAA=="}, "shape"),
        ],
    )
    def test_inconsistent_encoding_raises_naming_field(self, value, match):
        with pytest.raises(ValueError, match=f"transform: .*{match}"):
            _base.decode_array(value, "transform")


class TestDefaultHeaders:
    def test_api_key_sent_as_bearer_and_x_api_key(self):
        headers = _base.default_headers("secret")
        assert headers["Authorization"] == "Bearer secret"
        assert headers[C.API_KEY_HEADER] == "secret"

    def test_no_auth_headers_without_key(self):
        headers = _base.default_headers(None)
        assert "Authorization" not in headers and C.API_KEY_HEADER not in headers

    def test_empty_key_rejected(self):
        with pytest.raises(ValueError, match="api_key"):
            _base.default_headers("")


class TestBuildRegistrationCorrespondences:
    def test_body_carries_encoded_arrays_and_omits_unset_options(self):
        source = np.arange(6, dtype=np.float64).reshape(2, 3)
        spec = _base.build_registration_correspondences(RegistrationPair(source, source + 1, 0.05), "base64")
        assert (spec.method, spec.path) == ("POST", "/v1/registration/correspondences")
        assert set(spec.json) == {"source", "target", "voxel_size", "array_encoding"}
        assert spec.json["array_encoding"] == "base64"
        np.testing.assert_array_equal(_base.decode_array(spec.json["target"], "target"), source + 1)

    def test_list_encoding_does_not_ask_for_base64(self):
        pair = RegistrationPair([[0, 0, 0]], [[1, 1, 1]], 0.1, estimator="ransac", threshold=0.3)
        body = _base.build_registration_correspondences(pair, "list").json
        assert body == {
            "source": [[0.0, 0.0, 0.0]],
            "target": [[1.0, 1.0, 1.0]],
            "voxel_size": 0.1,
            "estimator": "ransac",
            "threshold": 0.3,
        }

    def test_body_is_json_serializable(self):
        pair = RegistrationPair(np.zeros((3, 3), np.float32), np.ones((3, 3), np.float32), 0.05)
        json.dumps(_base.build_registration_correspondences(pair, "base64").json)


class TestBuildBatch:
    def test_items_are_single_pair_bodies_in_order(self):
        pairs = [RegistrationPair(np.full((2, 3), i, float), np.zeros((2, 3)), 0.05) for i in range(3)]
        body = _base.build_registration_correspondences_batch(pairs, "list").json
        assert [item["source"][0][0] for item in body["items"]] == [0.0, 1.0, 2.0]

    def test_dict_items_are_validated(self):
        with pytest.raises(ValueError, match="voxel_size"):
            _base.build_registration_correspondences_batch(
                [{"source": [[0, 0, 0]], "target": [[0, 0, 0]], "voxel_size": -1}], "list"
            )

    def test_unknown_dict_field_rejected(self):
        with pytest.raises(ValueError, match="pairs"):
            _base.build_essential_correspondences_batch(
                [{"points1": [[0, 0]], "points2": [[0, 0]], "K": np.eye(3)}], "list"
            )

    def test_result_count_mismatch_is_a_response_error(self):
        spec = _base.build_essential_correspondences_batch(
            [EssentialPair([[0, 0]], [[1, 1]], np.eye(3))] * 2, "list"
        )
        item = {"essential": None, "rotation": None, "translation": None, "num_inliers": 0}
        with pytest.raises(APIResponseError, match="1 results for 2 items"):
            _base.handle_response(spec, 200, httpx.Headers(), json.dumps({"results": [item]}).encode())


class TestBuildEssentialImages:
    def test_multipart_fields_and_params_json(self):
        K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
        spec = _base.build_essential_images(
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
            _base.build_essential_images(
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
        spec = _base.build_essential_images(
            ("a.png", b"", "image/png"), ("b.png", b"", "image/png"), K1=np.eye(3), K2=None, dist1=None,
            dist2=None, max_features=8000, estimator=None, threshold=None, model=None, encoding="list",
            matcher="nn", ratio=0.9, contrast_threshold=0.01,
        )
        params = json.loads(spec.data["params"])
        assert (params["matcher"], params["ratio"], params["contrast_threshold"]) == ("nn", 0.9, 0.01)
        assert "estimator" not in params  # the server's default (poselib_prosac) applies

    @pytest.mark.parametrize("options, field", [
        ({"ratio": 0.0}, "ratio"), ({"ratio": 1.5}, "ratio"), ({"ratio": "x"}, "ratio"),
        ({"contrast_threshold": -1.0}, "contrast_threshold"), ({"matcher": 3}, "matcher"),
    ])
    def test_bad_matcher_options(self, options, field):
        with pytest.raises(ValueError, match=field):
            _base.build_essential_images(
                ("a.png", b"", "image/png"), ("b.png", b"", "image/png"), K1=np.eye(3), K2=None, dist1=None,
                dist2=None, max_features=None, estimator=None, threshold=None, model=None, encoding="list",
                **options,
            )


class TestBuildRegistrationPointclouds:
    def test_options_sent_only_when_set(self):
        cloud = np.zeros((5, 3))
        spec = _base.build_registration_pointclouds(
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
            _base.build_registration_pointclouds(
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
            _base.build_subspace_detect(
                np.zeros((5, 4)), kind="circle", threshold=None, model=None, encoding="list"
            )

    def test_points_need_two_columns(self):
        with pytest.raises(ValueError, match="points"):
            _base.build_subspace_detect(
                np.zeros((5, 1)), kind="line", threshold=None, model=None, encoding="list"
            )


class TestParseRegistration:
    def test_encoded_and_list_fields(self):
        T = np.eye(4)
        T[:3, 3] = [0.1, 0.2, 0.3]
        body = {
            "transform": _base.encode_array(T, "base64"),
            "inlier_probability": [0.9, 0.1],
            "inliers": [0],
            "num_inliers": 1,
            "model": "reg",
            "timing_ms": {"total": 3.5},
            "new_field": 7,
        }
        result = _base.parse_registration(_reply(body))
        np.testing.assert_array_equal(result.transform, T)
        np.testing.assert_array_equal(result.translation, [0.1, 0.2, 0.3])
        assert result.inliers.dtype == np.int64 and result.inliers.tolist() == [0]
        assert result.timing_ms["total"] == 3.5 and result.extra == {"new_field": 7}

    def test_null_transform_keeps_reason(self):
        body = {
            "transform": None,
            "inlier_probability": [],
            "inliers": [],
            "num_inliers": 0,
            "reason": "too few",
        }
        result = _base.parse_registration(_reply(body))
        assert result.transform is None and result.rotation is None and result.reason == "too few"

    def test_wrong_transform_shape_is_a_response_error(self):
        spec = _base.build_registration_correspondences(
            RegistrationPair([[0, 0, 0]], [[0, 0, 0]], 1.0), "list"
        )
        content = json.dumps({"transform": [[1, 0], [0, 1]], "num_inliers": 0}).encode()
        with pytest.raises(APIResponseError, match="4x4"):
            _base.handle_response(spec, 200, httpx.Headers(), content)


class TestParseSubspace:
    def test_subspace_basis_is_k_by_d(self):
        body = {
            "inlier_probability": [0.9, 0.8, 0.1],
            "inliers": [0, 1],
            "subspace": {"origin": [0, 0, 0, 0], "basis": [[1, 0, 0, 0]]},
        }
        result = _base.parse_subspace(_reply(body))
        assert result.subspace.basis.shape == (1, 4) and result.num_inliers == 2

    def test_null_subspace(self):
        body = {"inlier_probability": [0.1], "inliers": [], "num_inliers": 0, "subspace": None}
        assert _base.parse_subspace(_reply(body)).subspace is None


class TestParseModels:
    def test_models_object_and_bare_list_agree(self):
        item = {
            "name": "line-d4",
            "task": "line",
            "dimension": 4,
            "num_parameters": 1234,
            "sha256": "ab" * 32,
        }
        wrapped = _base.parse_models(_reply({"models": [item]}))
        bare = _base.parse_models(_reply([item]))
        assert wrapped[0].to_dict() == bare[0].to_dict()
        assert wrapped[0].num_parameters == 1234


class TestHandleResponse:
    def test_non_json_success_is_a_response_error_with_request_id(self):
        headers = httpx.Headers({"X-Request-ID": "r-1"})
        with pytest.raises(APIResponseError) as info:
            _base.handle_response(_base.build_models(), 200, headers, b"<html>")
        assert info.value.request_id == "r-1" and info.value.status_code == 200

    def test_missing_field_names_it(self):
        with pytest.raises(APIResponseError, match="status"):
            _base.handle_response(_base.build_health(), 200, httpx.Headers(), b"{}")

    def test_ready_accepts_503_as_an_answer(self):
        status = _base.handle_response(_base.build_ready(), 503, httpx.Headers(), b'{"status": "loading"}')
        assert status.ready is False and status.status_code == 503 and status.detail == {"status": "loading"}

    def test_metrics_is_text(self):
        text = _base.handle_response(_base.build_metrics(), 200, httpx.Headers(), b"# HELP x\nx 1\n")
        assert text == "# HELP x\nx 1\n"


class TestErrorFromResponse:
    @pytest.mark.parametrize(
        ("status", "kind"),
        [
            (400, BadRequestError),
            (401, AuthenticationError),
            (404, NotFoundError),
            (413, PayloadTooLargeError),
            (422, UnprocessableEntityError),
            (500, InternalServerError),
            (502, BadGatewayError),
            (503, ServiceUnavailableError),
            (504, GatewayTimeoutError),
            (418, APIStatusError),
        ],
    )
    def test_status_maps_to_class(self, status, kind):
        error = _base.error_from_response(status, httpx.Headers(), b'{"detail": "x"}')
        assert type(error) is kind and error.status_code == status

    def test_carries_message_request_id_and_body(self):
        headers = httpx.Headers({"X-Request-ID": "abc123"})
        error = _base.error_from_response(400, headers, b'{"detail": "K1 is singular"}')
        assert error.message == "K1 is singular" and error.request_id == "abc123"
        assert error.body == {"detail": "K1 is singular"}
        assert str(error) == "HTTP 400: K1 is singular (request id abc123)"

    def test_field_and_body_request_id(self):
        content = b'{"detail": "source: found NaN", "field": "source", "request_id": "from-body"}'
        error = _base.error_from_response(400, httpx.Headers(), content)
        assert error.field == "source" and error.request_id == "from-body"

    def test_422_details_name_the_field(self):
        content = json.dumps(
            {"detail": [{"loc": ["body", "voxel_size"], "msg": "Field required", "type": "missing"}]}
        ).encode()
        assert (
            _base.error_from_response(422, httpx.Headers(), content).message
            == "body.voxel_size: Field required"
        )

    def test_plain_text_body_is_the_message(self):
        error = _base.error_from_response(502, httpx.Headers(), b"upstream connect error", "Bad Gateway")
        assert error.message == "upstream connect error" and error.body == "upstream connect error"

    def test_empty_body_falls_back_to_reason(self):
        assert (
            _base.error_from_response(504, httpx.Headers(), b"", "Gateway Timeout").message
            == "Gateway Timeout"
        )

    def test_503_parses_retry_after(self):
        error = _base.error_from_response(503, httpx.Headers({"Retry-After": "3"}), b"{}")
        assert error.retry_after == 3.0


class TestParseRetryAfter:
    @pytest.mark.parametrize(
        ("value", "seconds"), [("2", 2.0), ("0.5", 0.5), ("-4", 0.0), (None, None), ("soon", None)]
    )
    def test_delay_seconds(self, value, seconds):
        assert _base.parse_retry_after(value) == seconds

    def test_http_date_relative_to_now(self):
        # 1994-11-06 08:49:37 GMT is 784111777 s after the epoch (RFC 9110's example date).
        assert _base.parse_retry_after("Sun, 06 Nov 1994 08:49:37 GMT", now=784111777 - 30) == pytest.approx(
            30
        )


def _status(status: int, retry_after: str | None = None) -> APIStatusError:
    headers = httpx.Headers({"Retry-After": retry_after} if retry_after else {})
    return _base.error_from_response(status, headers, b"")


class TestRetryDelay:
    @pytest.mark.parametrize("status", [400, 401, 404, 413, 422, 500])
    def test_never_retries_4xx_or_500(self, status):
        assert _base.retry_delay(_status(status), 0, 5) is None

    @pytest.mark.parametrize("status", [502, 503, 504])
    def test_retries_gateway_and_unavailable(self, status):
        assert _base.retry_delay(_status(status), 0, 5) is not None

    def test_honours_retry_after(self):
        assert _base.retry_delay(_status(503, "7"), 0, 5) == 7.0

    def test_retry_after_beyond_cap_is_not_retried(self):
        assert _base.retry_delay(_status(503, str(C.MAX_RETRY_AFTER + 1)), 0, 5) is None

    def test_zero_retry_after_falls_back_to_backoff(self):
        delay = _base.retry_delay(_status(503, "0"), 0, 5)
        assert (1 - C.RETRY_JITTER) * C.INITIAL_RETRY_DELAY <= delay <= C.INITIAL_RETRY_DELAY

    @pytest.mark.parametrize("attempt", [0, 1, 2, 3, 4, 5, 8])
    def test_backoff_doubles_up_to_cap_with_jitter(self, attempt):
        nominal = min(C.INITIAL_RETRY_DELAY * 2**attempt, C.MAX_RETRY_DELAY)
        delay = _base.retry_delay(_status(502), attempt, 10, random.Random(attempt))
        assert nominal * (1 - C.RETRY_JITTER) <= delay <= nominal

    def test_stops_after_max_retries(self):
        assert _base.retry_delay(_status(503, "1"), 2, 2) is None

    def test_connection_errors_are_retried(self):
        error = _base.connection_error(httpx.ConnectError("refused"), "http://x")
        assert isinstance(error, APIConnectionError) and _base.retry_delay(error, 0, 2) is not None

    def test_read_timeout_is_not_retried(self):
        error = _base.connection_error(httpx.ReadTimeout("slow"), "http://x")
        assert isinstance(error, APITimeoutError) and _base.retry_delay(error, 0, 2) is None

    def test_connect_timeout_is_retried(self):
        error = _base.connection_error(httpx.ConnectTimeout("slow"), "http://x")
        assert isinstance(error, APITimeoutError) and _base.retry_delay(error, 0, 2) is not None
