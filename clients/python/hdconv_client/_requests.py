"""Requests: one ``build_*`` function per route returning a :class:`RequestSpec` (method, path, body, and the
parser of its answer); the twins only send it. Arguments are validated here, before anything is sent.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import httpx
import numpy as np

from . import _constants as C
from ._responses import (
    Reply,
    parse_batch,
    parse_essential,
    parse_health,
    parse_models,
    parse_ready,
    parse_registration,
    parse_subspace,
)
from ._wire import encode_array
from .types import EssentialPair, RegistrationPair, as_points, check_option, check_positive, check_probability

if TYPE_CHECKING:  # result types: built by the parsers, named here in annotations only
    from .types import (
        EssentialResult,
        HealthStatus,
        ModelInfo,
        ReadinessStatus,
        RegistrationResult,
        SubspaceResult,
    )

__all__ = [
    "ESSENTIAL_BATCH",
    "REGISTRATION_BATCH",
    "BatchRoute",
    "RequestSpec",
    "build_batch",
    "build_essential_correspondences",
    "build_essential_images",
    "build_health",
    "build_metrics",
    "build_models",
    "build_ready",
    "build_registration_correspondences",
    "build_registration_pointclouds",
    "build_subspace_detect",
    "default_headers",
]

T = TypeVar("T")
P = TypeVar("P", RegistrationPair, EssentialPair)  # an item of a batch route
R = TypeVar("R")  # its result


@dataclass(frozen=True)
class RequestSpec(Generic[T]):
    """Everything needed to send one call and interpret its answer.

    Attributes:
        method: ``"GET"`` or ``"POST"``.
        path: route path relative to the base URL, e.g. ``"/v1/models"``.
        parse: turns a successful :class:`Reply` into the result (raises KeyError / ValueError / TypeError on
            a body that breaks the contract; the twins turn those into APIResponseError).
        json: JSON body, or None.
        files: multipart files ``{field: (filename, bytes, content_type)}``, or None.
        data: multipart form fields, or None.
        ok_statuses: statuses passed to ``parse`` instead of raising (``/readyz`` accepts 503).
        retry: whether retryable statuses and connection errors are retried for this call.
        text: parse the body as text instead of JSON.
    """

    method: str
    path: str
    parse: Callable[[Reply], T]
    json: Any = None
    files: Mapping[str, tuple[str, bytes, str]] | None = None
    data: Mapping[str, str] | None = None
    ok_statuses: frozenset[int] = field(default_factory=lambda: frozenset({200}))
    retry: bool = True
    text: bool = False


def default_headers(api_key: str | None, headers: Mapping[str, str] | None = None) -> dict[str, str]:
    """Headers sent with every request: User-Agent, Accept, the API key when given, then ``headers``.

    Args:
        api_key: the server's HDCONV_API_KEY, or None for a server without auth.
        headers: extra headers (e.g. for a gateway), applied last.
    """
    out = {"User-Agent": f"hdconv-client/{C.VERSION} httpx/{httpx.__version__}", "Accept": "application/json"}
    if api_key is not None:
        if not isinstance(api_key, str) or not api_key:
            raise ValueError("api_key must be a non-empty string or None")
        out["Authorization"] = f"Bearer {api_key}"
        out[C.API_KEY_HEADER] = api_key
    out.update(headers or {})
    return out


def _body(payload: dict[str, Any], encoding: str) -> dict[str, Any]:
    """Drop unset optional fields (so the server's defaults apply) and ask for ``encoding`` back."""
    out = {key: value for key, value in payload.items() if value is not None}
    if encoding == "base64":
        out["array_encoding"] = "base64"
    return out


def _registration_body(pair: RegistrationPair, encoding: str) -> dict[str, Any]:
    return _body(
        {
            "source": encode_array(pair.source, encoding),
            "target": encode_array(pair.target, encoding),
            "voxel_size": pair.voxel_size,
            "estimator": pair.estimator,
            "threshold": pair.threshold,
            "model": pair.model,
        },
        encoding,
    )


def _essential_body(pair: EssentialPair, encoding: str) -> dict[str, Any]:
    return _body(
        {
            "points1": encode_array(pair.points1, encoding),
            "points2": encode_array(pair.points2, encoding),
            "K1": pair.K1.tolist(),  # 9 numbers: lists are smaller than an encoded array
            "K2": None if pair.K2 is None else pair.K2.tolist(),
            "dist1": None if pair.dist1 is None else pair.dist1.tolist(),
            "dist2": None if pair.dist2 is None else pair.dist2.tolist(),
            "estimator": pair.estimator,
            "threshold": pair.threshold,
            "model": pair.model,
            "min_confident": pair.min_confident,
            "confident_search": pair.confident_search,
        },
        encoding,
    )


def build_health() -> RequestSpec[HealthStatus]:
    """GET /healthz (liveness). Not retried: a probe wants the current answer."""
    return RequestSpec("GET", "/healthz", parse_health, retry=False)


def build_ready() -> RequestSpec[ReadinessStatus]:
    """GET /readyz (readiness). A 503 is an answer (not ready yet), not an error, and is not retried."""
    return RequestSpec("GET", "/readyz", parse_ready, ok_statuses=frozenset({200, 503}), retry=False)


def build_models() -> RequestSpec[list[ModelInfo]]:
    """GET /v1/models."""
    return RequestSpec("GET", "/v1/models", parse_models)


def build_metrics() -> RequestSpec[str]:
    """GET /metrics (Prometheus text exposition)."""
    return RequestSpec("GET", "/metrics", lambda reply: str(reply.body), text=True)


def build_registration_correspondences(
    pair: RegistrationPair, encoding: str
) -> RequestSpec[RegistrationResult]:
    """POST /v1/registration/correspondences for one validated pair."""
    return RequestSpec(
        "POST",
        "/v1/registration/correspondences",
        parse_registration,
        json=_registration_body(pair, encoding),
    )


@dataclass(frozen=True)
class BatchRoute(Generic[P, R]):
    """A batch route: ``{"items": [body, ...]}`` -> ``{"results": [result, ...]}``, one result per item in order.

    Attributes:
        path: route path.
        kind: the pair type of an item (a dict of its fields is accepted too, and validated the same way).
        body: the request body of one validated item, given the array encoding.
        parse: the result of one item of the answer.
    """

    path: str
    kind: type[P]
    body: Callable[[P, str], dict[str, Any]]
    parse: Callable[[Mapping[str, Any]], R]


REGISTRATION_BATCH = BatchRoute("/v1/registration/correspondences/batch", RegistrationPair, _registration_body,
                                parse_registration)
ESSENTIAL_BATCH = BatchRoute("/v1/essential/correspondences/batch", EssentialPair, _essential_body, parse_essential)


def build_batch(route: BatchRoute[P, R], pairs: Sequence[P | Mapping[str, Any]], encoding: str) -> RequestSpec[list[R]]:
    """POST many pairs to a batch route (one batched network forward on the server); results come in order."""
    items = [route.body(_as_pair(pair, route.kind, "pairs"), encoding) for pair in pairs]
    return RequestSpec(
        "POST", route.path, lambda reply: parse_batch(reply, route.parse, len(items)), json={"items": items}
    )


def build_registration_pointclouds(
    source: Any,
    target: Any,
    *,
    voxel_size: float,
    estimator: str | None,
    refine: str | None,
    model: str | None,
    encoding: str,
    threshold: float | None = None,
    mutual: bool | None = None,
) -> RequestSpec[RegistrationResult]:
    """POST /v1/registration/pointclouds. Validates: source [M, 3], target [K, 3] finite, voxel_size > 0,
    threshold in [0, 1], mutual a bool."""
    if mutual is not None and not isinstance(mutual, bool):
        raise ValueError(f"mutual must be a bool, got {type(mutual).__name__}")
    body = _body(
        {
            "source": encode_array(as_points(source, "source", 3), encoding),
            "target": encode_array(as_points(target, "target", 3), encoding),
            "voxel_size": check_positive(voxel_size, "voxel_size"),
            "estimator": check_option(estimator, "estimator"),
            "refine": check_option(refine, "refine"),
            "threshold": check_probability(threshold, "threshold"),
            "mutual": mutual,
            "model": check_option(model, "model"),
        },
        encoding,
    )
    return RequestSpec("POST", "/v1/registration/pointclouds", parse_registration, json=body)


def build_essential_correspondences(pair: EssentialPair, encoding: str) -> RequestSpec[EssentialResult]:
    """POST /v1/essential/correspondences for one validated pair."""
    return RequestSpec(
        "POST", "/v1/essential/correspondences", parse_essential, json=_essential_body(pair, encoding)
    )


def build_essential_images(
    image1: tuple[str, bytes, str],
    image2: tuple[str, bytes, str],
    *,
    K1: Any,
    K2: Any,
    dist1: Any,
    dist2: Any,
    max_features: int | None,
    estimator: str | None,
    threshold: float | None,
    model: str | None,
    encoding: str,
    matcher: str | None = None,
    ratio: float | None = None,
    contrast_threshold: float | None = None,
    descriptor: str | None = None,
) -> RequestSpec[EssentialResult]:
    """POST /v1/essential/images (multipart: ``image1``, ``image2`` and the JSON string ``params``).

    Args:
        image1, image2: ``(filename, PNG or JPEG bytes, content type)``, as ``io.encode_image`` returns.
        K1, K2, dist1, dist2, estimator, threshold, model: as in :class:`EssentialPair` (validated here).
        max_features: SIFT keypoints per image (> 0), or None for the server's default.
        encoding: response array encoding requested.
        matcher: ``"ratio"``, ``"nn"``, ``"mutual_nn"``, ``"mutual_ratio"`` or ``"top2"`` (the server checks the
            name), or None for the server's default.
        ratio: Lowe's ratio threshold in (0, 1], or None.
        contrast_threshold: SIFT contrast threshold (> 0), or None.
        descriptor: ``"sift"`` or ``"rootsift"`` (the server checks the name), or None for the served network's own.
    """
    # EssentialPair validates K / dist / threshold the same way as the correspondence route.
    empty = np.zeros((0, 2))
    pair = EssentialPair(empty, empty, K1, K2, dist1, dist2, estimator, threshold, model)
    if max_features is not None and (
        isinstance(max_features, bool) or not isinstance(max_features, int) or max_features <= 0
    ):
        raise ValueError(f"max_features must be a positive integer, got {max_features!r}")
    params = _essential_body(pair, "list")
    for key in ("points1", "points2"):
        del params[key]
    if ratio is not None and not 0.0 < check_positive(ratio, "ratio") <= 1.0:
        raise ValueError(f"ratio must be in (0, 1], got {ratio!r}")
    if contrast_threshold is not None:
        check_positive(contrast_threshold, "contrast_threshold")
    params.update(_body({"max_features": max_features, "matcher": check_option(matcher, "matcher"), "ratio": ratio,
                         "contrast_threshold": contrast_threshold,
                         "descriptor": check_option(descriptor, "descriptor")}, encoding))
    return RequestSpec(
        "POST",
        "/v1/essential/images",
        parse_essential,
        files={"image1": image1, "image2": image2},
        data={"params": json.dumps(params)},
    )


def build_subspace_detect(
    points: Any, *, kind: str, threshold: float | None, model: str | None, encoding: str
) -> RequestSpec[SubspaceResult]:
    """POST /v1/subspace/detect. Validates: points [N, D] finite with D >= 2, kind "line" | "plane"."""
    if kind not in ("line", "plane"):
        raise ValueError(f"kind must be 'line' or 'plane', got {kind!r}")
    body = _body(
        {
            "points": encode_array(as_points(points, "points", min_dimension=2), encoding),
            "kind": kind,
            "threshold": check_probability(threshold, "threshold"),
            "model": check_option(model, "model"),
        },
        encoding,
    )
    return RequestSpec("POST", "/v1/subspace/detect", parse_subspace, json=body)


def _as_pair(item: Any, kind: type[P], name: str) -> P:
    if isinstance(item, kind):
        return item
    if isinstance(item, Mapping):
        try:
            return kind(**item)
        except TypeError as exc:  # unknown or missing field
            raise ValueError(
                f"{name}: each item must be a {kind.__name__} or its fields as a dict: {exc}"
            ) from None
    raise ValueError(f"{name}: each item must be a {kind.__name__} or a dict, got {type(item).__name__}")
