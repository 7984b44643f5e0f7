"""service.deps: the optional API key (bearer or X-API-Key) on every route but health, and content types."""

from __future__ import annotations

import json

import pytest

from tests.service.conftest import API_KEY
from tests.service.scenes import registration_scene

_scene = registration_scene(seed=0, n=10)
BODY = {"source": _scene.source.tolist(), "target": _scene.target.tolist(), "voxel_size": 0.05, "estimator": "none"}
PROTECTED = [("GET", "/v1/models", None), ("GET", "/metrics", None),
             ("POST", "/v1/registration/correspondences", BODY),
             ("POST", "/v1/subspace/detect", {"points": [[0, 0, 0]] * 5, "kind": "line"})]


class TestRequireApiKey:
    @pytest.mark.parametrize("method, path, body", PROTECTED)
    def test_missing_key_is_401_with_a_bearer_challenge(self, strict_server, method, path, body):
        with strict_server.client() as client:
            response = client.request(method, path, json=body)
        assert response.status_code == 401
        assert response.headers["www-authenticate"] == "Bearer"
        assert response.json()["field"] == "authorization"

    @pytest.mark.parametrize("headers", [{"Authorization": f"Bearer {API_KEY}"}, {"X-API-Key": API_KEY}])
    def test_bearer_token_or_header_key_is_accepted(self, strict_server, headers):
        with strict_server.client(headers=headers) as client:
            assert client.get("/v1/models").status_code == 200
            assert client.get("/metrics").status_code == 200

    @pytest.mark.parametrize("headers", [{"Authorization": "Bearer wrong"}, {"X-API-Key": API_KEY[:-1]},
                                         {"Authorization": f"Basic {API_KEY}"}, {"X-API-Key": API_KEY + "x"}])
    def test_wrong_keys_are_401(self, strict_server, headers):
        with strict_server.client(headers=headers) as client:
            assert client.get("/v1/models").status_code == 401

    @pytest.mark.parametrize("path", ["/healthz", "/readyz"])
    def test_health_needs_no_key(self, strict_server, path):
        with strict_server.client() as client:
            assert client.get(path).status_code == 200

    def test_without_a_configured_key_nothing_is_asked(self, client):
        assert client.get("/v1/models").status_code == 200
        assert client.post("/v1/registration/correspondences", json=BODY).status_code == 200
        assert client.get("/metrics", headers={"X-API-Key": "anything"}).status_code == 200


class TestRequireJson:
    @pytest.mark.parametrize("content_type", ["application/json; charset=utf-8", "application/vnd.hdconv+json"])
    def test_json_media_types_are_accepted(self, client, content_type):

        response = client.post("/v1/registration/correspondences", content=json.dumps(BODY).encode(),
                               headers={"content-type": content_type})
        assert response.status_code == 200, response.text

    @pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded", "multipart/form-data"])
    def test_other_media_types_are_415(self, client, content_type):
        response = client.post("/v1/registration/correspondences", content=b"{}", headers={"content-type": content_type})
        assert response.status_code == 415 and response.json()["field"] == "content-type"
