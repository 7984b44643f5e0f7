"""What :class:`Client` and :class:`AsyncClient` share: their configuration, checked once, and the call state.

The twins subclass :class:`BaseClient` and add only I/O: the httpx client they open, and how they send and
sleep. Requests are built by ``_requests``, answers parsed by ``_responses``, retries decided by ``_retry``.
"""

from __future__ import annotations

import random
from collections.abc import Mapping
from typing import Any, Generic, TypeVar

import httpx

from . import _constants as C
from ._requests import RequestSpec, default_headers
from ._retry import Attempts
from ._wire import check_encoding

__all__ = ["BaseClient", "make_timeout"]

T = TypeVar("T")
TransportT = TypeVar("TransportT")


def make_timeout(timeout: float | httpx.Timeout | None) -> httpx.Timeout:
    """``timeout`` seconds for read / write / pool with a short connect timeout, or an ``httpx.Timeout`` as is.

    Args:
        timeout: seconds (> 0), an ``httpx.Timeout``, or None for no timeout at all.
    """
    if isinstance(timeout, httpx.Timeout):
        return timeout
    if timeout is None:
        return httpx.Timeout(None)
    seconds = float(timeout)
    if not seconds > 0:
        raise ValueError(f"timeout must be > 0 seconds or None, got {timeout!r}")
    return httpx.Timeout(seconds, connect=min(C.DEFAULT_CONNECT_TIMEOUT, seconds))


def _check_retries(max_retries: int) -> int:
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise ValueError(f"max_retries must be an integer >= 0, got {max_retries!r}")
    return max_retries


class BaseClient(Generic[TransportT]):
    """Configuration of an hdconv client; the arguments are documented on :class:`hdconv_client.Client`.

    Subclasses implement :meth:`_open`, which opens their httpx client with the given options.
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
        transport: TransportT | None = None,
    ) -> None:
        if not isinstance(base_url, str) or not base_url.startswith(("http://", "https://")):
            raise ValueError(f"base_url must be an http:// or https:// URL, got {base_url!r}")
        self.base_url = base_url.rstrip("/")
        self.max_retries = _check_retries(max_retries)
        self.array_encoding = check_encoding(array_encoding)
        self._rng = random.Random()
        self._http = self._open(
            base_url=self.base_url,
            headers=default_headers(api_key, headers),
            timeout=make_timeout(timeout),
            transport=transport,
        )

    def _open(self, **options: Any) -> Any:
        """The httpx client (``httpx.Client`` / ``httpx.AsyncClient``) built from ``options``."""
        raise NotImplementedError

    def _attempts(self, spec: RequestSpec[T]) -> Attempts[T]:
        """The retry state of one call of ``spec`` under this client's retry settings."""
        return Attempts(spec, self.base_url, self.max_retries, self._rng)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(base_url={self.base_url!r}, array_encoding={self.array_encoding!r})"
