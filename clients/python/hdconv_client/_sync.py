"""Blocking client: :class:`Client` over ``httpx.Client``.

Its twin :class:`hdconv_client.AsyncClient` has the same methods with the same signatures; both share their
configuration and call state through ``_base`` and their requests through ``_requests``, and differ only in
how they send them and sleep between retries.
"""

from __future__ import annotations

import time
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

__all__ = ["Client"]

T = TypeVar("T")

_sleep = time.sleep  # module attribute so that the retry-timeline tests can record the delays instead


class Client(BaseClient[httpx.BaseTransport]):
    """Blocking client of an hdconv server.

    Arrays go in and come out as numpy arrays; by default they travel base64-encoded (DESIGN.md), which is
    exact and about 4x smaller than decimal JSON. Calls raise :mod:`hdconv_client.errors` exceptions; 502 /
    503 / 504 and connection failures are retried with backoff, honouring the server's Retry-After.

    Example:
        >>> with Client("http://127.0.0.1:8000") as client:             # doctest: +SKIP
        ...     result = client.registration_correspondences(src, tgt, voxel_size=0.05)
        ...     result.transform                                         # float64 [4, 4] T_target_source

    Args:
        base_url: server URL, e.g. ``"http://127.0.0.1:8000"`` (a path prefix behind a gateway is kept).
            The SDK never reads the environment; the CLI maps HDCONV_URL onto this.
        api_key: the server's HDCONV_API_KEY, sent as ``Authorization: Bearer`` (and ``X-API-Key``); None
            for a server without auth.
        timeout: seconds per request (connect capped at 5 s), an ``httpx.Timeout``, or None for none.
        max_retries: retries after the first attempt (0 disables retrying).
        array_encoding: ``"base64"`` (default) or ``"list"`` for arrays in both directions.
        headers: extra headers for every request (e.g. a gateway's).
        transport: an httpx transport (``httpx.MockTransport`` in tests, ``httpx.HTTPTransport(retries=...)``,
            ...); None for the default.
    """

    _http: httpx.Client

    def _open(self, **options: Any) -> httpx.Client:
        return httpx.Client(**options)

    # -- lifecycle ------------------------------------------------------------------------------------------

    def close(self) -> None:
        """Close the connection pool (also done by leaving a ``with`` block)."""
        self._http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- transport ------------------------------------------------------------------------------------------

    def _send(self, spec: RequestSpec[T]) -> T:
        attempts = self._attempts(spec)
        while True:
            try:
                return attempts.result(self._http.request(**attempts.request))
            except (httpx.TransportError, APIStatusError) as exc:
                _sleep(attempts.next_delay(exc))

    # -- service routes -------------------------------------------------------------------------------------

    def health(self) -> HealthStatus:
        """GET /healthz: liveness. Returns ``HealthStatus(status="ok")`` while the process serves."""
        return self._send(_requests.build_health())

    def ready(self) -> ReadinessStatus:
        """GET /readyz: ``ready`` is True once every checkpoint is loaded and warmed up (a 503 is False)."""
        return self._send(_requests.build_ready())

    def wait_until_ready(self, timeout: float = 60.0, interval: float = 0.25) -> ReadinessStatus:
        """Poll /readyz until the server is ready.

        Args:
            timeout: seconds to keep trying (connection refused counts as not ready: the server may be
                starting).
            interval: seconds between polls.

        Raises:
            APITimeoutError: when the server is not ready after ``timeout`` seconds.
        """
        poll = ReadinessPoll(self.base_url, timeout)
        while True:
            try:
                answer: ReadinessStatus | APIConnectionError = self.ready()
            except APIConnectionError as exc:
                answer = exc
            status = poll.check(answer)
            if status is not None:
                return status
            time.sleep(interval)

    def models(self) -> list[ModelInfo]:
        """GET /v1/models: the loaded models with their checkpoint metadata."""
        return self._send(_requests.build_models())

    def metrics(self) -> str:
        """GET /metrics: Prometheus text exposition (request counts, latency histograms, queue depth)."""
        return self._send(_requests.build_metrics())

    # -- registration ---------------------------------------------------------------------------------------

    def registration_correspondences(
        self,
        source: np.ndarray,
        target: np.ndarray,
        *,
        voxel_size: float,
        estimator: str | None = None,
        threshold: float | None = None,
        model: str | None = None,
    ) -> RegistrationResult:
        """Filter 3D-3D correspondences with the 6D network and estimate the rigid transform.

        Args:
            source: float [N, 3] points in the source frame (metres); row i is paired with ``target[i]``.
            target: float [N, 3] points in the target frame (metres).
            voxel_size: metres (> 0); the 6D grid is ``(x, x') / voxel_size``.
            estimator: ``"procrustes"`` (default on the server), ``"ransac"``, ``"fgr"`` or ``"none"``.
            threshold: inlier probability threshold in [0, 1] (server default 0.5).
            model: checkpoint name (see :meth:`models`); None: the server's default.

        Returns:
            ``transform`` float64 [4, 4] ``T_target_source`` (or None with a ``reason``), per-correspondence
            ``inlier_probability`` [N] in input order, ``inliers``, ``num_inliers``, ``timing_ms``.

        Raises:
            ValueError: for a bad argument (before sending). BadRequestError etc.: see :mod:`.errors`.
        """
        pair = RegistrationPair(source, target, voxel_size, estimator, threshold, model)
        return self._send(_requests.build_registration_correspondences(pair, self.array_encoding))

    def registration_correspondences_batch(
        self, pairs: Sequence[RegistrationPair | Mapping[str, Any]]
    ) -> list[RegistrationResult]:
        """Many correspondence sets in one request (one batched network forward on the server).

        Args:
            pairs: :class:`RegistrationPair` items, or dicts of its fields.

        Returns:
            One :class:`RegistrationResult` per item, in order.
        """
        return self._send(_requests.build_batch(_requests.REGISTRATION_BATCH, pairs, self.array_encoding))

    def registration_pointclouds(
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
        """Register two raw point clouds: downsample, FPFH, match, filter, estimate, refine.

        Args:
            source: float [M, 3] source cloud (metres), e.g. from :func:`hdconv_client.io.read_point_cloud`.
            target: float [K, 3] target cloud (metres).
            voxel_size: metres (> 0): downsampling and network quantization size.
            estimator: as in :meth:`registration_correspondences`.
            refine: ``"icp"`` (server default) or ``"none"``.
            threshold: inlier probability threshold in [0, 1] (server default 0.5).
            mutual: keep only mutual nearest neighbours in FPFH space (server default False).
            model: checkpoint name; None: the server's default.

        Returns:
            ``transform`` float64 [4, 4] ``T_target_source`` (or None with a ``reason``),
            ``num_correspondences``, ``num_inliers``, ``correspondences`` int64 [C, 2] (source index,
            target index), ``timing_ms``.
        """
        return self._send(_requests.build_registration_pointclouds(
            source, target, voxel_size=voxel_size, estimator=estimator, refine=refine, threshold=threshold,
            mutual=mutual, model=model, encoding=self.array_encoding))

    # -- essential ------------------------------------------------------------------------------------------

    def essential_correspondences(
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
        """Filter 2D-2D matches with the 4D network and estimate E, R, t.

        Args:
            points1: float [N, 2] pixels in image 1 (x right, y down, origin at the top-left pixel's centre).
            points2: float [N, 2] pixels in image 2; row i matches ``points1[i]``.
            K1: float [3, 3] intrinsics of camera 1; K2: of camera 2 (None: same as K1).
            dist1, dist2: OpenCV distortion coefficients, or None.
            estimator: ``"weighted8pt"``, ``"magsac"``, ``"ransac"``, ``"poselib"`` or ``"poselib_prosac"``
                (PROSAC in order of probability, the most accurate; the server's default).
            threshold: inlier probability threshold in [0, 1]; None: server default (0.5, or 0.05 for
                ``"poselib_prosac"``).
            model: checkpoint name; None: the server's default.
            min_confident: estimate only where at least this many matches have probability >= 0.5, else no
                estimate at once (the server's default, None, is 0: always estimate).
            confident_search: where the full search would run and 32 to half of the predicted inliers have
                probability >= 0.5, search those alone (faster on SfM pairs padded with doubtful matches; the
                server's default, None, is False).

        Returns:
            ``essential`` [3, 3] with ``u2^T E u1 = 0``, ``rotation`` [3, 3], unit ``translation`` [3] with
            ``x_cam2 = R @ x_cam1 + t`` (or None with a ``reason``), ``inlier_probability`` [N], ``inliers``.
        """
        pair = EssentialPair(points1, points2, K1, K2, dist1, dist2, estimator, threshold, model, min_confident,
                             confident_search)
        return self._send(_requests.build_essential_correspondences(pair, self.array_encoding))

    def essential_correspondences_batch(
        self, pairs: Sequence[EssentialPair | Mapping[str, Any]]
    ) -> list[EssentialResult]:
        """Many match sets in one request (one batched network forward on the server).

        Args:
            pairs: :class:`EssentialPair` items, or dicts of its fields.

        Returns:
            One :class:`EssentialResult` per item, in order.
        """
        return self._send(_requests.build_batch(_requests.ESSENTIAL_BATCH, pairs, self.array_encoding))

    def essential_images(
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
        """Relative pose from two images: SIFT, match, filter, estimate (on the server).

        Args:
            image1, image2: a PNG / JPEG file path, its bytes, or a uint8 array [H, W] / [H, W, 3] (BGR, as
                OpenCV reads it; sent as PNG).
            K1, K2, dist1, dist2, estimator, threshold, model: as in :meth:`essential_correspondences`.
            max_features: SIFT keypoints per image (8 to the server's limit, 20,000); None: the server's default.
            matcher: putative matches: ``"ratio"`` (Lowe's ratio test), ``"nn"`` (every nearest neighbour: the
                network filters), ``"mutual_nn"``, ``"mutual_ratio"`` or ``"top2"``; None: the server's default.
            ratio: Lowe's ratio threshold in (0, 1] of the ratio matchers; None: the server's default (0.8).
            contrast_threshold: SIFT contrast threshold (> 0; lower finds more keypoints on low texture); None:
                the server's default (0.01).
            descriptor: ``"sift"`` or ``"rootsift"``; None: the one the served network was trained on (the
                server's default network: RootSIFT).

        Returns:
            The estimate plus ``num_correspondences`` and the matches used, ``points1`` / ``points2``
            float [C, 2] pixels.
        """
        return self._send(_requests.build_essential_images(
            encode_image(image1, "image1"), encode_image(image2, "image2"), K1=K1, K2=K2, dist1=dist1, dist2=dist2,
            max_features=max_features, estimator=estimator, threshold=threshold, model=model,
            encoding=self.array_encoding, matcher=matcher, ratio=ratio, contrast_threshold=contrast_threshold,
            descriptor=descriptor))

    # -- subspace -------------------------------------------------------------------------------------------

    def subspace_detect(
        self, points: np.ndarray, *, kind: str, threshold: float | None = None, model: str | None = None
    ) -> SubspaceResult:
        """Inlier probability of lying on a line or plane, and the fitted subspace.

        Args:
            points: float [N, D] points (D >= 2), in the cube [-1, 1]^D the models were trained on.
            kind: ``"line"`` or ``"plane"``.
            threshold: inlier probability threshold in [0, 1].
            model: checkpoint name; None: the server's model for ``kind`` and D.

        Returns:
            ``inlier_probability`` [N], ``inliers``, and ``subspace`` (origin [D], orthonormal basis [k, D])
            or None when fewer than k + 1 inliers were found.
        """
        return self._send(_requests.build_subspace_detect(
            points, kind=kind, threshold=threshold, model=model, encoding=self.array_encoding))
