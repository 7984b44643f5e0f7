"""Every error case of DESIGN.md, one row each: (request, status, field). Nothing a client sends gives a 500.

Rows run against the strict server (API key, 1 MB bodies, 5,000 points, 250,000-pixel images, 4 batch items).
For a 422 the field must appear in one of FastAPI's ``loc`` paths; otherwise it is the body's ``field``.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from tests.service.scenes import K_TEST, encode, essential_scene, registration_scene

REG = "/v1/registration/correspondences"
CLOUDS = "/v1/registration/pointclouds"
ESS = "/v1/essential/correspondences"
IMAGES = "/v1/essential/images"
SUB = "/v1/subspace/detect"

_reg = registration_scene(seed=0, n=20)
_ess = essential_scene(seed=0, n=20)
REG_BODY = {"source": _reg.source.tolist(), "target": _reg.target.tolist(), "voxel_size": 0.05}
ESS_BODY = {"points1": _ess.points1.tolist(), "points2": _ess.points2.tolist(), "K1": K_TEST.tolist()}
SUB_BODY = {"points": np.random.default_rng(0).uniform(-1, 1, (30, 4)).tolist(), "kind": "line"}
SINGULAR_K = [[500.0, 0.0, 320.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]


def png(width: int, height: int) -> bytes:
    texture = np.random.default_rng(0).integers(0, 256, (height, width), dtype=np.uint8)
    return cv2.imencode(".png", texture)[1].tobytes()


PARAMS = json.dumps({"K1": K_TEST.tolist()})
IMAGE = png(64, 48)


def raw(body) -> dict:
    """Request kwargs sending ``body`` as JSON with NaN / Infinity tokens (Python's json accepts them;
    httpx's ``json=`` refuses to write them)."""
    return {"content": json.dumps(body).encode(), "headers": {"content-type": "application/json"}}


def with_(body: dict, **changes) -> dict:
    return {**body, **changes}


def without(body: dict, key: str) -> dict:
    return {k: v for k, v in body.items() if k != key}


def rows(body: dict, key: str, value) -> dict:
    return {**body, key: value}


def files(image1=IMAGE, image2=IMAGE, params=PARAMS) -> dict:
    parts = {"params": (None, params)}
    if image1 is not None:
        parts["image1"] = ("a.png", image1, "image/png")
    if image2 is not None:
        parts["image2"] = ("b.png", image2, "image/png")
    return {"files": parts}


def nan_at(array: list, row: int, column: int, value=float("nan")) -> list:
    copy = [list(r) for r in array]
    copy[row][column] = value
    return copy


def _chunks(data: bytes):
    for start in range(0, len(data), 65536):
        yield data[start:start + 65536]


BIG_LIST = np.zeros((60_000, 3)).tolist()  # ~1.3 MB of JSON: over the strict server's 1 MB
# (id, path, httpx request kwargs, status, field)
CASES = [
    # registration: malformed body (422)
    ("reg-missing-voxel", REG, {"json": without(REG_BODY, "voxel_size")}, 422, "voxel_size"),
    ("reg-zero-voxel", REG, {"json": with_(REG_BODY, voxel_size=0)}, 422, "voxel_size"),
    ("reg-negative-voxel", REG, {"json": with_(REG_BODY, voxel_size=-0.1)}, 422, "voxel_size"),
    ("reg-nan-voxel", REG, raw(with_(REG_BODY, voxel_size=float("nan"))), 422, "voxel_size"),
    ("reg-string-voxel", REG, {"json": with_(REG_BODY, voxel_size="big")}, 422, "voxel_size"),
    ("reg-ragged", REG, {"json": with_(REG_BODY, source=[[0, 0, 0], [1, 1]])}, 422, "source"),
    ("reg-strings", REG, {"json": with_(REG_BODY, source=[["a", "b", "c"]] * 3)}, 422, "source"),
    ("reg-null-entry", REG, {"json": with_(REG_BODY, source=nan_at(REG_BODY["source"], 0, 0, None))}, 422, "source"),
    ("reg-scalar-array", REG, {"json": with_(REG_BODY, target=5)}, 422, "target"),
    ("reg-bad-base64", REG, {"json": with_(REG_BODY, source={"dtype": "float64", "shape": [1, 3], "data": "@@"})},
     422, "source"),
    ("reg-base64-short", REG, {"json": with_(REG_BODY, source={**encode(np.zeros((2, 3))), "shape": [3, 3]})},
     422, "source"),
    ("reg-base64-dtype", REG, {"json": with_(REG_BODY, source={**encode(np.zeros((2, 3))), "dtype": "int64"})},
     422, "source"),
    ("reg-unknown-estimator", REG, {"json": with_(REG_BODY, estimator="magic")}, 422, "estimator"),
    ("reg-threshold-range", REG, {"json": with_(REG_BODY, threshold=1.5)}, 422, "threshold"),
    ("reg-unknown-field", REG, {"json": with_(REG_BODY, voxelsize=0.05)}, 422, "voxelsize"),
    ("reg-bad-encoding", REG, {"json": with_(REG_BODY, array_encoding="hex")}, 422, "array_encoding"),
    ("reg-invalid-json", REG, {"content": b'{"source": [', "headers": {"content-type": "application/json"}},
     422, "body"),
    ("reg-not-an-object", REG, {"json": [1, 2, 3]}, 422, "body"),
    ("reg-empty-body", REG, {"content": b"", "headers": {"content-type": "application/json"}}, 422, "body"),
    ("reg-not-utf8", REG, {"content": b'{"source": "\xff"}', "headers": {"content-type": "application/json"}},
     422, "body"),
    # registration: unusable values (400)
    ("reg-wrong-dimension", REG, {"json": with_(REG_BODY, source=np.zeros((20, 2)).tolist())}, 400, "source"),
    ("reg-flat-array", REG, {"json": with_(REG_BODY, source=[0.0] * 60)}, 400, "source"),
    ("reg-mismatched-lengths", REG, {"json": with_(REG_BODY, target=REG_BODY["target"][:-1])}, 400, "target"),
    ("reg-too-few", REG, {"json": with_(REG_BODY, source=REG_BODY["source"][:2], target=REG_BODY["target"][:2])},
     400, "source"),
    ("reg-empty", REG, {"json": with_(REG_BODY, source=[], target=[])}, 400, "source"),
    ("reg-nan", REG, raw(with_(REG_BODY, source=nan_at(REG_BODY["source"], 3, 1))), 400, "source"),
    ("reg-inf-base64", REG, {"json": with_(REG_BODY, target=encode(np.array(nan_at(REG_BODY["target"], 0, 2,
                                                                                  float("inf")))))}, 400, "target"),
    ("reg-unknown-model", REG, {"json": with_(REG_BODY, model="nope")}, 400, "model"),
    ("reg-grid-out-of-range", REG, {"json": with_(REG_BODY, voxel_size=1e-16)}, 400, "voxel_size"),
    ("reg-bad-timeout-header", REG, {"json": REG_BODY, "headers": {"X-Request-Timeout": "-1"}}, 400,
     "x-request-timeout"),
    ("reg-model-of-other-task", REG, {"json": with_(REG_BODY, model="line-d4-test")}, 400, "model"),
    # registration: limits (413), content type (415)
    ("reg-too-many-points", REG, {"json": with_(REG_BODY, source=encode(np.zeros((5001, 3))),
                                                 target=encode(np.zeros((5001, 3))))}, 413, "source"),
    ("reg-body-too-large", REG, {"json": with_(REG_BODY, source=BIG_LIST, target=BIG_LIST)}, 413, "body"),
    ("reg-chunked-body-too-large", REG, {"content": _chunks(json.dumps(with_(REG_BODY, source=BIG_LIST)).encode()),
                                         "headers": {"content-type": "application/json"}}, 413, "body"),
    ("reg-text-plain", REG, {"content": json.dumps(REG_BODY).encode(), "headers": {"content-type": "text/plain"}},
     415, "content-type"),
    ("reg-no-content-type", REG, {"content": json.dumps(REG_BODY).encode()}, 415, "content-type"),
    # registration batch
    ("batch-empty", f"{REG}/batch", {"json": {"items": []}}, 422, "items"),
    ("batch-not-a-list", f"{REG}/batch", {"json": {"items": REG_BODY}}, 422, "items"),
    ("batch-too-many-items", f"{REG}/batch", {"json": {"items": [REG_BODY] * 5}}, 413, "items"),
    ("batch-bad-item", f"{REG}/batch", {"json": {"items": [REG_BODY, with_(REG_BODY, target=REG_BODY["target"][:5])]}},
     400, "items.1.target"),
    ("batch-malformed-item", f"{REG}/batch", {"json": {"items": [REG_BODY, without(REG_BODY, "source")]}},
     422, "items.1.source"),
    # raw clouds
    ("clouds-wrong-dimension", CLOUDS, {"json": with_(REG_BODY, target=np.zeros((20, 4)).tolist())}, 400, "target"),
    ("clouds-nan", CLOUDS, raw(with_(REG_BODY, source=nan_at(REG_BODY["source"], 1, 1))), 400, "source"),
    ("clouds-too-many-points", CLOUDS, {"json": with_(REG_BODY, target=encode(np.zeros((5001, 3))))}, 413, "target"),
    ("clouds-bad-refine", CLOUDS, {"json": with_(REG_BODY, refine="gicp")}, 422, "refine"),
    ("clouds-tiny-voxel", CLOUDS, {"json": with_(REG_BODY, voxel_size=1e-12)}, 400, "voxel_size"),
    ("clouds-too-many-after-downsampling", CLOUDS, {"json": with_(REG_BODY, source=encode(
        np.random.default_rng(0).uniform(0, 1, (3000, 3))), voxel_size=0.001)}, 413, "source"),
    # essential
    ("ess-missing-K1", ESS, {"json": without(ESS_BODY, "K1")}, 422, "K1"),
    ("ess-unknown-estimator", ESS, {"json": with_(ESS_BODY, estimator="lmeds")}, 422, "estimator"),
    ("ess-wrong-dimension", ESS, {"json": with_(ESS_BODY, points1=np.zeros((20, 3)).tolist())}, 400, "points1"),
    ("ess-mismatched-lengths", ESS, {"json": with_(ESS_BODY, points2=ESS_BODY["points2"][:-3])}, 400, "points2"),
    ("ess-too-few-magsac", ESS, {"json": with_(ESS_BODY, points1=ESS_BODY["points1"][:4],
                                               points2=ESS_BODY["points2"][:4])}, 400, "points1"),
    ("ess-too-few-8pt", ESS, {"json": with_(ESS_BODY, points1=ESS_BODY["points1"][:7],
                                            points2=ESS_BODY["points2"][:7], estimator="weighted8pt")}, 400, "points1"),
    ("ess-nan", ESS, raw(with_(ESS_BODY, points2=nan_at(ESS_BODY["points2"], 2, 0))), 400, "points2"),
    ("ess-singular-K1", ESS, {"json": with_(ESS_BODY, K1=SINGULAR_K)}, 400, "K1"),
    ("ess-singular-K2", ESS, {"json": with_(ESS_BODY, K2=SINGULAR_K)}, 400, "K2"),
    ("ess-inf-K1", ESS, raw(with_(ESS_BODY, K1=nan_at(K_TEST.tolist(), 0, 0, float("inf")))), 400, "K1"),
    ("ess-K1-shape", ESS, {"json": with_(ESS_BODY, K1=[[500.0, 0.0], [0.0, 500.0]])}, 400, "K1"),
    ("ess-dist-length", ESS, {"json": with_(ESS_BODY, dist1=[0.1, 0.01, 0.0])}, 400, "dist1"),
    ("ess-dist-nan", ESS, raw(with_(ESS_BODY, dist2=[0.1, float("nan"), 0.0, 0.0])), 400, "dist2"),
    ("ess-too-many-points", ESS, {"json": with_(ESS_BODY, points1=encode(np.zeros((5001, 2))),
                                                points2=encode(np.zeros((5001, 2))))}, 413, "points1"),
    ("ess-min-confident-negative", ESS, {"json": with_(ESS_BODY, min_confident=-1)}, 422, "min_confident"),
    ("ess-min-confident-float", ESS, {"json": with_(ESS_BODY, min_confident=2.5)}, 422, "min_confident"),
    ("ess-min-confident-text", ESS, {"json": with_(ESS_BODY, min_confident="some")}, 422, "min_confident"),
    ("ess-confident-search-text", ESS, {"json": with_(ESS_BODY, confident_search="maybe")}, 422,
     "confident_search"),
    ("ess-confident-search-number", ESS, {"json": with_(ESS_BODY, confident_search=2)}, 422, "confident_search"),
    ("ess-batch-bad-item", f"{ESS}/batch", {"json": {"items": [ESS_BODY, with_(ESS_BODY, K1=SINGULAR_K)]}},
     400, "items.1.K1"),
    # images (multipart)
    ("img-missing-image1", IMAGES, files(image1=None), 422, "image1"),
    ("img-missing-params", IMAGES, {"files": {"image1": ("a.png", IMAGE), "image2": ("b.png", IMAGE)}}, 422, "params"),
    ("img-not-an-image", IMAGES, files(image1=b"GIF89a not really"), 400, "image1"),
    ("img-empty-file", IMAGES, files(image2=b""), 400, "image2"),
    ("img-truncated-png", IMAGES, files(image2=png(64, 48)[:60]), 400, "image2"),
    ("img-too-many-pixels", IMAGES, files(image1=png(600, 500)), 413, "image1"),
    ("img-params-not-json", IMAGES, files(params="{K1: nope"), 422, "params"),
    ("img-params-missing-K1", IMAGES, files(params="{}"), 422, "params.K1"),
    ("img-params-singular-K1", IMAGES, files(params=json.dumps({"K1": SINGULAR_K})), 400, "params.K1"),
    ("img-params-features", IMAGES, files(params=json.dumps({"K1": K_TEST.tolist(), "max_features": 0})),
     422, "params.max_features"),
    ("img-json-body", IMAGES, {"json": {"params": PARAMS}}, 415, "content-type"),
    # subspace
    ("sub-unknown-kind", SUB, {"json": with_(SUB_BODY, kind="circle")}, 422, "kind"),
    ("sub-flat", SUB, {"json": with_(SUB_BODY, points=[0.1] * 30)}, 400, "points"),
    ("sub-too-few", SUB, {"json": with_(SUB_BODY, points=SUB_BODY["points"][:1])}, 400, "points"),
    ("sub-dimension-too-small", SUB, {"json": with_(SUB_BODY, points=np.zeros((10, 1)).tolist())}, 400, "points"),
    ("sub-dimension-not-served", SUB, {"json": with_(SUB_BODY, points=np.zeros((10, 6)).tolist())}, 400, "points"),
    ("sub-nan", SUB, raw(with_(SUB_BODY, points=nan_at(SUB_BODY["points"], 5, 3))), 400, "points"),
    ("sub-too-many-points", SUB, {"json": with_(SUB_BODY, points=encode(np.zeros((5001, 4))))}, 413, "points"),
    ("sub-too-many-dimensions", SUB, {"json": with_(SUB_BODY, points=encode(np.zeros((10, 65))))}, 413, "points"),
    # auth (401) and a task without a checkpoint (503)
    ("auth-missing", REG, {"json": REG_BODY, "headers": {"X-API-Key": ""}}, 401, "authorization"),
    ("auth-wrong", REG, {"json": REG_BODY, "headers": {"X-API-Key": "wrong"}}, 401, "authorization"),
    ("no-plane-model", SUB, {"json": with_(SUB_BODY, kind="plane")}, 503, None),
]


def error_fields(response) -> list[str | None]:
    body = response.json()
    if response.status_code != 422:
        return [body["field"]]
    fields = []
    for error in body["detail"]:
        location = [str(part) for part in error["loc"][1:] if not (isinstance(part, int) and len(error["loc"]) == 2)]
        fields.append(".".join(location) or "body")
    return fields


@pytest.mark.parametrize("path, request_kwargs, status, field", [case[1:] for case in CASES],
                         ids=[case[0] for case in CASES])
def test_bad_input_gets_its_status_naming_the_field(strict_client, path, request_kwargs, status, field):
    response = strict_client.post(path, **request_kwargs)
    assert response.status_code == status, response.text
    assert field in error_fields(response), response.text
    assert response.headers["x-request-id"]
    if status in (400, 413, 415):
        assert field.split(".")[-1] in response.json()["detail"], response.text
    if status == 503:
        assert int(response.headers["retry-after"]) >= 1


def test_the_server_still_serves_after_the_bad_inputs(strict_client):
    assert strict_client.get("/healthz").json() == {"status": "ok"}
    assert strict_client.get("/v1/models").status_code == 200
