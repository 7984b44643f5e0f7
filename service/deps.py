"""Dependencies routes declare in their signatures: settings, the model registry, the API key, the content type.

Everything lives on ``app.state`` (set by ``create_app`` and its lifespan), so tests can build several apps in
one process and override any of these with ``app.dependency_overrides``.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from email.message import Message
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer

from service.errors import Unavailable, UnsupportedMediaType
from service.guard import check_api_key
from service.registry import ModelRegistry
from service.settings import Settings

__all__ = [
    "AdmissionDep",
    "ApiKeyDep",
    "JsonBodyDep",
    "MultipartBodyDep",
    "RegistryDep",
    "SettingsDep",
    "admit_request",
    "get_registry",
    "get_settings",
    "require_api_key",
    "require_json",
    "require_multipart",
]

# auto_error=False: a missing key is ours to report (401 with our body), and only when a key is configured.
_bearer = HTTPBearer(auto_error=False, description="HDCONV_API_KEY as a bearer token")
_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="HDCONV_API_KEY")


def get_settings(request: Request) -> Settings:
    """The app's :class:`Settings`."""
    return request.app.state.settings


def get_registry(request: Request) -> ModelRegistry:
    """The app's :class:`ModelRegistry`; 503 while the lifespan has not built it yet."""
    registry = getattr(request.app.state, "registry", None)
    if registry is None:
        raise Unavailable("models are still loading; see /readyz", retry_after_s=2.0)
    return registry


SettingsDep = Annotated[Settings, Depends(get_settings)]
RegistryDep = Annotated[ModelRegistry, Depends(get_registry)]


async def require_api_key(
    request: Request,
    settings: SettingsDep,
    # Read through request.headers below; declared so that the OpenAPI document names both schemes.
    bearer: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
    api_key: Annotated[str | None, Depends(_api_key_header)],
) -> None:
    """Accept the request when no key is configured, or when it presents ``Authorization: Bearer <key>`` or
    ``X-API-Key: <key>``; compared in constant time.

    ``service.guard.RequestGuard`` has already decided this before the body was read (the same check); the
    dependency declares the security schemes in the OpenAPI document and guards an app mounted without it.

    Raises:
        Unauthorized: a key is configured and neither header carries it (401).
    """
    if settings.api_key is None:
        return
    check_api_key(settings.api_key.get_secret_value(), request.headers)


def _media_type(request: Request) -> tuple[str, str]:
    message = Message()
    message["content-type"] = request.headers.get("content-type", "")
    return message.get_content_maintype(), message.get_content_subtype()


def require_json(request: Request) -> None:
    """415 unless the body is declared ``application/json`` (or ``application/*+json``)."""
    maintype, subtype = _media_type(request)
    if not (maintype == "application" and (subtype == "json" or subtype.endswith("+json"))):
        got = request.headers.get("content-type") or "none"
        raise UnsupportedMediaType(f"content-type: expected application/json, got {got}", field="content-type")


def require_multipart(request: Request) -> None:
    """415 unless the body is declared ``multipart/form-data``."""
    if _media_type(request) != ("multipart", "form-data"):
        got = request.headers.get("content-type") or "none"
        raise UnsupportedMediaType(f"content-type: expected multipart/form-data, got {got}", field="content-type")


ApiKeyDep = Depends(require_api_key)
JsonBodyDep = Depends(require_json)
MultipartBodyDep = Depends(require_multipart)


async def admit_request(request: Request) -> AsyncIterator[None]:
    """Hold one of the service's HDCONV_MAX_QUEUE + HDCONV_MAX_BATCH request slots while the route runs.

    ``service.guard.RequestGuard`` takes the slot before the body is read and marks the scope; only a request
    that did not pass the guard takes it here.

    Raises:
        Unavailable: every slot is taken (503 + Retry-After), before any model or estimator work.
    """
    if request.scope.get("hdconv.admitted"):
        yield
        return
    # async: runs on the event loop, so the counter needs no lock.
    with request.app.state.admission.admit():
        yield


AdmissionDep = Depends(admit_request)
