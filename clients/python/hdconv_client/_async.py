"""Non-blocking client: :class:`AsyncClient` over ``httpx.AsyncClient``.

Same methods, arguments, results and errors as :class:`hdconv_client.Client` (see its docstrings); each
method is a coroutine. Configuration and call state come from ``_base``, requests from ``_requests``; only
sending and sleeping differ.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping, Sequence
from typing import Any, Self, TypeVar

import httpx
import numpy as np

from . import _requests
from ._base import BaseClient
from ._requests import RequestSpec
from ._retry import ReadinessPoll
from .errors import APIConnectionError, APIStatusError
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


class AsyncClient(BaseClient[httpx.AsyncBaseTransport]):
    """Asyncio client of an hdconv server; the twin of :class:`hdconv_client.Client`.

    Example:
        >>> async with AsyncClient("http://127.0.0.1:8000") as client:            # doctest: +SKIP
        ...     results = await asyncio.gather(*(client.essential_correspondences(p1, p2, K1=K)
        ...                                      for p1, p2 in pairs))

    Args:
        base_url, api_key, timeout, max_retries, array_encoding, headers: as for :class:`Client`.
        transport: an ``httpx.AsyncBaseTransport`` (``httpx.MockTransport`` in tests); None for the default.
    """

    _http: httpx.AsyncClient

    def _open(self, **options: Any) -> httpx.AsyncClient:
        return httpx.AsyncClient(**options)

    async def aclose(self) -> None:
        """Close the connection pool (also done by leaving an ``async with`` block)."""
        await self._http.aclose()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc_info: object) -> None:
        await self.aclose()

    async def _send(self, spec: RequestSpec[T]) -> T:
        attempts = self._attempts(spec)
        while True:
            try:
                return attempts.result(await self._http.request(**attempts.request))
            except (httpx.TransportError, APIStatusError) as exc:
                await _sleep(attempts.next_delay(exc))

    async def health(self) -> HealthStatus:
        """GET /healthz; see :meth:`Client.health`."""
        return await self._send(_requests.build_health())

    async def ready(self) -> ReadinessStatus:
        """GET /readyz; see :meth:`Client.ready`."""
        return await self._send(_requests.build_ready())

    async def wait_until_ready(self, timeout: float = 60.0, interval: float = 0.25) -> ReadinessStatus:
        """Poll /readyz until the server is ready; see :meth:`Client.wait_until_ready`."""
        poll = ReadinessPoll(self.base_url, timeout)
        while True:
            try:
                answer: ReadinessStatus | APIConnectionError = await self.ready()
            except APIConnectionError as exc:
                answer = exc
            status = poll.check(answer)
            if status is not None:
                return status
            await asyncio.sleep(interval)

    async def models(self) -> list[ModelInfo]:
        """GET /v1/models; see :meth:`Client.models`."""
        return await self._send(_requests.build_models())

    async def metrics(self) -> str:
        """GET /metrics; see :meth:`Client.metrics`."""
        return await self._send(_requests.build_metrics())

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
        return await self._send(_requests.build_registration_correspondences(pair, self.array_encoding))

    async def registration_correspondences_batch(
        self, pairs: Sequence[RegistrationPair | Mapping[str, Any]]
    ) -> list[RegistrationResult]:
        """POST /v1/registration/correspondences/batch; see :meth:`Client.registration_correspondences_batch`."""
        return await self._send(_requests.build_batch(_requests.REGISTRATION_BATCH, pairs, self.array_encoding))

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
        return await self._send(_requests.build_registration_pointclouds(
            source, target, voxel_size=voxel_size, estimator=estimator, refine=refine, threshold=threshold,
            mutual=mutual, model=model, encoding=self.array_encoding))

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
        min_confident: int | None = None,
        confident_search: bool | None = None,
    ) -> EssentialResult:
        """POST /v1/essential/correspondences; see :meth:`Client.essential_correspondences`."""
        pair = EssentialPair(points1, points2, K1, K2, dist1, dist2, estimator, threshold, model, min_confident,
                             confident_search)
        return await self._send(_requests.build_essential_correspondences(pair, self.array_encoding))

    async def essential_correspondences_batch(
        self, pairs: Sequence[EssentialPair | Mapping[str, Any]]
    ) -> list[EssentialResult]:
        """POST /v1/essential/correspondences/batch; see :meth:`Client.essential_correspondences_batch`."""
        return await self._send(_requests.build_batch(_requests.ESSENTIAL_BATCH, pairs, self.array_encoding))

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
        descriptor: str | None = None,
    ) -> EssentialResult:
        """POST /v1/essential/images; see :meth:`Client.essential_images`.

        Image files are read (and arrays PNG-encoded) in a worker thread so the event loop keeps running.
        """
        first, second = await asyncio.gather(
            asyncio.to_thread(encode_image, image1, "image1"),
            asyncio.to_thread(encode_image, image2, "image2"),
        )
        return await self._send(_requests.build_essential_images(
            first, second, K1=K1, K2=K2, dist1=dist1, dist2=dist2, max_features=max_features, estimator=estimator,
            threshold=threshold, model=model, encoding=self.array_encoding, matcher=matcher, ratio=ratio,
            contrast_threshold=contrast_threshold, descriptor=descriptor))

    async def subspace_detect(
        self, points: np.ndarray, *, kind: str, threshold: float | None = None, model: str | None = None
    ) -> SubspaceResult:
        """POST /v1/subspace/detect; see :meth:`Client.subspace_detect`."""
        return await self._send(_requests.build_subspace_detect(
            points, kind=kind, threshold=threshold, model=model, encoding=self.array_encoding))
