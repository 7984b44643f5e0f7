"""GET /v1/models: every loaded checkpoint's metadata, and which tasks have none."""

from __future__ import annotations

import json

from service.routers.common import json_response
from tests.service.conftest import TEST_MODELS


class TestListModels:
    def test_lists_every_checkpoint_with_its_metadata(self, client, checkpoint_dir):
        result = client.get("/v1/models").json()
        assert result["ready"] is True
        assert [m["name"] for m in result["models"]] == sorted(TEST_MODELS)
        for model in result["models"]:
            meta = json.loads((checkpoint_dir / f"{model['name']}.json").read_text())
            for key in ("task", "dimension", "kernel", "channels", "num_parameters", "sha256", "training", "metrics"):
                assert model[key] == meta[key], key

    def test_tasks_without_a_checkpoint_are_unavailable_with_a_reason(self, client):
        tasks = {task["task"]: task for task in client.get("/v1/models").json()["tasks"]}
        assert tasks["plane"]["available"] is False and "plane" in tasks["plane"]["reason"]
        assert tasks["line"] == {"task": "line", "available": True, "models": ["line-d3-test", "line-d4-test"],
                                 "reason": None}
        assert tasks["registration"]["available"] and tasks["essential"]["available"]


def _refuse_constant(token: str):
    raise ValueError(f"{token} is not JSON")


class TestStrictJson:
    def test_non_finite_metadata_is_null_never_a_nan_token(self, quiet_server):
        # json.loads would accept NaN / Infinity; JSON (RFC 8259) has no such tokens, so parse strictly.
        with quiet_server.client() as client:
            text = client.get("/v1/models").text
        models = {m["name"]: m for m in json.loads(text, parse_constant=_refuse_constant)["models"]}
        assert models["line-d3-test"]["metrics"] == {"mse": None, "f1": None, "ap": 0.5}

    def test_route_responses_write_null_for_non_finite_floats(self):
        # What every inference route returns (and the error handlers): no NaN / Infinity token.

        body = json_response({"a": float("nan"), "b": [float("inf"), -float("inf"), 1.5]}).body
        assert json.loads(body, parse_constant=_refuse_constant) == {"a": None, "b": [None, None, 1.5]}
