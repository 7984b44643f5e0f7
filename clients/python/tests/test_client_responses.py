"""Tests of hdconv_client._responses: response parsing, status -> error, Retry-After."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from hdconv_client import _requests, _responses, _wire
from hdconv_client.errors import (
    APIResponseError,
    APIStatusError,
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
from hdconv_client.types import RegistrationPair


def _reply(body: object, status: int = 200) -> _responses.Reply:
    return _responses.Reply(status, httpx.Headers(), body)



class TestParseRegistration:
    def test_encoded_and_list_fields(self):
        T = np.eye(4)
        T[:3, 3] = [0.1, 0.2, 0.3]
        body = {
            "transform": _wire.encode_array(T, "base64"),
            "inlier_probability": [0.9, 0.1],
            "inliers": [0],
            "num_inliers": 1,
            "model": "reg",
            "timing_ms": {"total": 3.5},
            "new_field": 7,
        }
        result = _responses.parse_registration(_reply(body))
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
        result = _responses.parse_registration(_reply(body))
        assert result.transform is None and result.rotation is None and result.reason == "too few"

    def test_wrong_transform_shape_is_a_response_error(self):
        spec = _requests.build_registration_correspondences(
            RegistrationPair([[0, 0, 0]], [[0, 0, 0]], 1.0), "list"
        )
        content = json.dumps({"transform": [[1, 0], [0, 1]], "num_inliers": 0}).encode()
        with pytest.raises(APIResponseError, match="4x4"):
            _responses.handle_response(spec, 200, httpx.Headers(), content)


class TestParseSubspace:
    def test_subspace_basis_is_k_by_d(self):
        body = {
            "inlier_probability": [0.9, 0.8, 0.1],
            "inliers": [0, 1],
            "subspace": {"origin": [0, 0, 0, 0], "basis": [[1, 0, 0, 0]]},
        }
        result = _responses.parse_subspace(_reply(body))
        assert result.subspace.basis.shape == (1, 4) and result.num_inliers == 2

    def test_null_subspace(self):
        body = {"inlier_probability": [0.1], "inliers": [], "num_inliers": 0, "subspace": None}
        assert _responses.parse_subspace(_reply(body)).subspace is None


class TestParseModels:
    def test_models_object_and_bare_list_agree(self):
        item = {
            "name": "line-d4",
            "task": "line",
            "dimension": 4,
            "num_parameters": 1234,
            "sha256": "ab" * 32,
        }
        wrapped = _responses.parse_models(_reply({"models": [item]}))
        bare = _responses.parse_models(_reply([item]))
        assert wrapped[0].to_dict() == bare[0].to_dict()
        assert wrapped[0].num_parameters == 1234
        assert dict(wrapped[0].estimator_thresholds) == {} and dict(wrapped[0].estimator_search_inliers) == {}

    def test_estimator_metadata_is_typed_not_extra(self):
        item = {
            "name": "essential-sc",
            "task": "essential",
            "estimator_thresholds": {"poselib_prosac": 0.05, "magsac": 0.5},
            "estimator_search_inliers": {"poselib_prosac": 128},
            "estimator_refine_probability": {"poselib_prosac": 0.3},
            "domain": None,
        }
        (model,) = _responses.parse_models(_reply({"models": [item]}))
        assert dict(model.estimator_thresholds) == {"poselib_prosac": 0.05, "magsac": 0.5}
        assert dict(model.estimator_search_inliers) == {"poselib_prosac": 128}
        assert isinstance(model.estimator_search_inliers["poselib_prosac"], int)
        assert dict(model.estimator_refine_probability) == {"poselib_prosac": 0.3}
        assert set(model.extra) == {"domain"}
        nulls = _responses.parse_models(_reply([{**item, "estimator_thresholds": None,
                                                 "estimator_search_inliers": None}]))[0]
        assert dict(nulls.estimator_thresholds) == {} and dict(nulls.estimator_search_inliers) == {}

    def test_the_descriptor_is_typed(self):
        (model,) = _responses.parse_models(_reply([{"name": "m", "task": "essential", "descriptor": "rootsift"}]))
        assert model.descriptor == "rootsift" and "descriptor" not in model.extra
        content = json.dumps({"models": [{"name": "m", "task": "essential", "descriptor": 3}]})
        with pytest.raises(APIResponseError, match="descriptor"):
            _responses.handle_response(_requests.build_models(), 200, httpx.Headers(), content.encode())

    @pytest.mark.parametrize("value", [[128], {"poselib_prosac": "many"}])
    def test_malformed_estimator_metadata_is_a_response_error(self, value):
        content = json.dumps({"models": [{"name": "m", "task": "essential", "estimator_search_inliers": value}]})
        with pytest.raises(APIResponseError, match="estimator_search_inliers"):
            _responses.handle_response(_requests.build_models(), 200, httpx.Headers(), content.encode())


class TestHandleResponse:
    def test_non_json_success_is_a_response_error_with_request_id(self):
        headers = httpx.Headers({"X-Request-ID": "r-1"})
        with pytest.raises(APIResponseError) as info:
            _responses.handle_response(_requests.build_models(), 200, headers, b"<html>")
        assert info.value.request_id == "r-1" and info.value.status_code == 200

    def test_missing_field_names_it(self):
        with pytest.raises(APIResponseError, match="status"):
            _responses.handle_response(_requests.build_health(), 200, httpx.Headers(), b"{}")

    def test_ready_accepts_503_as_an_answer(self):
        status = _responses.handle_response(_requests.build_ready(), 503, httpx.Headers(), b'{"status": "loading"}')
        assert status.ready is False and status.status_code == 503 and status.detail == {"status": "loading"}

    def test_metrics_is_text(self):
        text = _responses.handle_response(_requests.build_metrics(), 200, httpx.Headers(), b"# HELP x\nx 1\n")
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
        error = _responses.error_from_response(status, httpx.Headers(), b'{"detail": "x"}')
        assert type(error) is kind and error.status_code == status

    def test_carries_message_request_id_and_body(self):
        headers = httpx.Headers({"X-Request-ID": "abc123"})
        error = _responses.error_from_response(400, headers, b'{"detail": "K1 is singular"}')
        assert error.message == "K1 is singular" and error.request_id == "abc123"
        assert error.body == {"detail": "K1 is singular"}
        assert str(error) == "HTTP 400: K1 is singular (request id abc123)"

    def test_field_and_body_request_id(self):
        content = b'{"detail": "source: found NaN", "field": "source", "request_id": "from-body"}'
        error = _responses.error_from_response(400, httpx.Headers(), content)
        assert error.field == "source" and error.request_id == "from-body"

    def test_422_details_name_the_field(self):
        content = json.dumps(
            {"detail": [{"loc": ["body", "voxel_size"], "msg": "Field required", "type": "missing"}]}
        ).encode()
        assert (
            _responses.error_from_response(422, httpx.Headers(), content).message
            == "body.voxel_size: Field required"
        )

    def test_plain_text_body_is_the_message(self):
        error = _responses.error_from_response(502, httpx.Headers(), b"upstream connect error", "Bad Gateway")
        assert error.message == "upstream connect error" and error.body == "upstream connect error"

    def test_empty_body_falls_back_to_reason(self):
        assert (
            _responses.error_from_response(504, httpx.Headers(), b"", "Gateway Timeout").message
            == "Gateway Timeout"
        )

    def test_503_parses_retry_after(self):
        error = _responses.error_from_response(503, httpx.Headers({"Retry-After": "3"}), b"{}")
        assert error.retry_after == 3.0


class TestParseRetryAfter:
    @pytest.mark.parametrize(
        ("value", "seconds"), [("2", 2.0), ("0.5", 0.5), ("-4", 0.0), (None, None), ("soon", None)]
    )
    def test_delay_seconds(self, value, seconds):
        assert _responses.parse_retry_after(value) == seconds

    def test_http_date_relative_to_now(self):
        # 1994-11-06 08:49:37 GMT is 784111777 s after the epoch (RFC 9110's example date).
        assert _responses.parse_retry_after("Sun, 06 Nov 1994 08:49:37 GMT", now=784111777 - 30) == pytest.approx(
            30
        )
