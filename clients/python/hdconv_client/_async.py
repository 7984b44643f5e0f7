"""Non-blocking client: :class:`AsyncClient` over ``httpx.AsyncClient``.

Same methods, arguments, results and errors as :class:`hdconv_client.Client` (see its docstrings); each
method is a coroutine. Requests are built by ``_base``; only sending and sleeping differ.
"""

from __future__ import annotations

import asyncio
import random
import time
import uuid
from collections.abc import Mapping, Sequence
from typing import Any, Self, TypeVar

import httpx
import numpy as np

from . import _base
from . import _constants as C
from ._sync import _check_retries, make_timeout
from .errors import APIConnectionError, APIStatusError, HdconvError
from .io import ImageInput, encode_image
from .types import (
    EssentialPair,
    EssentialResult,
    HealthStatus,
    ModelInfo,
    ReadinessStatus,
    RegistrationPair,
    RegistrationResult,
    SubspaceResult,
)

__all__ = ["AsyncClient"]

T = TypeVar("T")

_sleep = asyncio.sleep  # module attribute so that the retry-timeline tests can record the delays instead


class AsyncClient:
    """Asyncio client of an hdconv server; the twin of :class:`hdconv_client.Client`.

    Example:
        >>> async with AsyncClient("http://127.0.0.1:8000") as client:            # doctest: +SKIP
        ...     results = await asyncio.gather(*(client.essential_correspondences(p1, p2, K1=K)
        ...                                      for p1, p2 in pairs))

    Args:
        base_url, api_key, timeout, max_retries, array_encoding, headers: as for :class:`Client`.
        transport: an ``httpx.AsyncBaseTransport`` (``httpx.MockTransport`` in tests); None for the default.
    """

    def __init__(
        self,
        base_url: str = C.DEFAULT_BASE_URL,
        *,
        api_key: str | None = None,
        timeout: float | httpx.Timeout | None = C.DEFAULT_TIMEOUT,
        max_retries: int = C.DEFAULT_MAX_RETRIES,
        array_encoding: str = C.DEFAULT_ARRAY_ENCODING,
        headers: Mapping[str, str] | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        if not isinstance(base_url, str) or not base_url.startswith(("http://", "https://")):
            raise ValueError(f"base_url must be an http:// or https:// URL, got {base_url!r}")
        self.base_url = base_url.rstrip("/")
        self.max_retries = _check_retries(max_retries)
        self.array_encoding = _base.check_encoding(array_encoding)
        self._rng = random.Random()
        self._http = httpx.AsyncClient(
            base_url=self.base_url,
            headers=_base.default_headers(api_key, headers),
            timeout=make_timeout(timeout),
            transport=transport,
        )

    async def aclose(self) -> None:
        """Close the connection pool (also done by leaving an ``async with`` block)."""
        await self._http.aclose()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.aclose()

    def __repr__(self) -> str:
        return f"AsyncClient(base_url={self.base_url!r}, array_encoding={self.array_encoding!r})"

    async def _send(self, spec: _base.RequestSpec[T]) -> T:
        attempt = 0
        # One id for the logical call, sent on every attempt: the server logs (and echoes) it, so the
        # attempts of a retried call can be found together.
        headers = {C.REQUEST_ID_HEADER: uuid.uuid4().hex}
        while True:
            try:
                response = await self._http.request(
                    spec.method, spec.path, json=spec.json, files=spec.files, data=spec.data, headers=headers
                )
            except httpx.TransportError as exc:
                error: HdconvError = _base.connection_error(exc, f"{self.base_url}{spec.path}")
            else:
                try:
                    return _base.handle_response(
                        spec, response.status_code, response.headers, response.content, response.reason_phrase
                    )
                except APIStatusError as exc:
                    error = exc
            delay = _base.retry_delay(error, attempt, self.max_retries if spec.retry else 0, self._rng)
            if delay is None:
                raise error
            await _sleep(delay)
            attempt += 1

    async def health(self) -> HealthStatus:
        """GET /healthz; see :meth:`Client.health`."""
        return await self._send(_base.build_health())

    async def ready(self) -> ReadinessStatus:
        """GET /readyz; see :meth:`Client.ready`."""
        return await self._send(_base.build_ready())

    async def wait_until_ready(self, timeout: float = 60.0, interval: float = 0.25) -> ReadinessStatus:
        """Poll /readyz until the server is ready; see :meth:`Client.wait_until_ready`."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                status = await self.ready()
                last = f"/readyz answered {status.status_code}: {status.detail}"
                if status.ready:
                    return status
            except APIConnectionError as exc:
                last = exc.message
            if time.monotonic() >= deadline:
                raise _base.not_ready_error(self.base_url, timeout, last)
            await asyncio.sleep(interval)

    async def models(self) -> list[ModelInfo]:
        """GET /v1/models; see :meth:`Client.models`."""
        return await self._send(_base.build_models())

    async def metrics(self) -> str:
        """GET /metrics; see :meth:`Client.metrics`."""
        return await self._send(_base.build_metrics())

    async def registration_correspondences(
        self,
        source: np.ndarray,
        target: np.ndarray,
        *,
        voxel_size: float,
        estimator: str | None = None,
        threshold: float | None = None,
        model: str | None = None,
    ) -> RegistrationResult:
        """POST /v1/registration/correspondences; see :meth:`Client.registration_correspondences`."""
        pair = RegistrationPair(source, target, voxel_size, estimator, threshold, model)
        return await self._send(_base.build_registration_correspondences(pair, self.array_encoding))

    async def registration_correspondences_batch(
        self, pairs: Sequence[RegistrationPair | Mapping[str, Any]]
    ) -> list[RegistrationResult]:
        """POST /v1/registration/correspondences/batch; see :meth:`Client.registration_correspondences_batch`."""
        return await self._send(_base.build_registration_correspondences_batch(pairs, self.array_encoding))

    async def registration_pointclouds(
        self,
        source: np.ndarray,
        target: np.ndarray,
        *,
        voxel_size: float,
        estimator: str | None = None,
        refine: str | None = None,
        threshold: float | None = None,
        mutual: bool | None = None,
        model: str | None = None,
    ) -> RegistrationResult:
        """POST /v1/registration/pointclouds; see :meth:`Client.registration_pointclouds`."""
        spec = _base.build_registration_pointclouds(
            source,
            target,
            voxel_size=voxel_size,
            estimator=estimator,
            refine=refine,
            threshold=threshold,
            mutual=mutual,
            model=model,
            encoding=self.array_encoding,
        )
        return await self._send(spec)

    async def essential_correspondences(
        self,
        points1: np.ndarray,
        points2: np.ndarray,
        *,
        K1: np.ndarray,
        K2: np.ndarray | None = None,
        dist1: np.ndarray | None = None,
        dist2: np.ndarray | None = None,
        estimator: str | None = None,
        threshold: float | None = None,
        model: str | None = None,
    ) -> EssentialResult:
        """POST /v1/essential/correspondences; see :meth:`Client.essential_correspondences`."""
        pair = EssentialPair(points1, points2, K1, K2, dist1, dist2, estimator, threshold, model)
        return await self._send(_base.build_essential_correspondences(pair, self.array_encoding))

    async def essential_correspondences_batch(
        self, pairs: Sequence[EssentialPair | Mapping[str, Any]]
    ) -> list[EssentialResult]:
        """POST /v1/essential/correspondences/batch; see :meth:`Client.essential_correspondences_batch`."""
        return await self._send(_base.build_essential_correspondences_batch(pairs, self.array_encoding))

    async def essential_images(
        self,
        image1: ImageInput,
        image2: ImageInput,
        *,
        K1: np.ndarray,
        K2: np.ndarray | None = None,
        dist1: np.ndarray | None = None,
        dist2: np.ndarray | None = None,
        max_features: int | None = None,
        estimator: str | None = None,
        threshold: float | None = None,
        model: str | None = None,
        matcher: str | None = None,
        ratio: float | None = None,
        contrast_threshold: float | None = None,
    ) -> EssentialResult:
        """POST /v1/essential/images; see :meth:`Client.essential_images`.

        Image files are read (and arrays PNG-encoded) in a worker thread so the event loop keeps running.
        """
        first, second = await asyncio.gather(
            asyncio.to_thread(encode_image, image1, "image1"),
            asyncio.to_thread(encode_image, image2, "image2"),
        )
        spec = _base.build_essential_images(
            first,
            second,
            K1=K1,
            K2=K2,
            dist1=dist1,
            dist2=dist2,
            max_features=max_features,
            estimator=estimator,
            threshold=threshold,
            model=model,
            encoding=self.array_encoding,
            matcher=matcher,
            ratio=ratio,
            contrast_threshold=contrast_threshold,
        )
        return await self._send(spec)

    async def subspace_detect(
        self, points: np.ndarray, *, kind: str, threshold: float | None = None, model: str | None = None
    ) -> SubspaceResult:
        """POST /v1/subspace/detect; see :meth:`Client.subspace_detect`."""
        spec = _base.build_subspace_detect(
            points, kind=kind, threshold=threshold, model=model, encoding=self.array_encoding
        )
        return await self._send(spec)
