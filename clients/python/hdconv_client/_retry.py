"""Retries without I/O: the policy (STYLE.md section 6: which failures are retried, how long to wait), the
attempts of one call (:class:`Attempts`) and the readiness poll (:class:`ReadinessPoll`) that both twins drive.
"""

from __future__ import annotations

import random
import time
import uuid
from typing import Any, Generic, TypeVar

import httpx

from . import _constants as C
from ._requests import RequestSpec
from ._responses import connection_error, handle_response, parse_retry_after
from .errors import APIConnectionError, APIStatusError, APITimeoutError, HdconvError
from .types import ReadinessStatus

__all__ = ["Attempts", "ReadinessPoll", "not_ready_error", "retry_delay"]

T = TypeVar("T")


def _retryable(error: HdconvError) -> bool:
    if isinstance(error, APIStatusError):
        return error.status_code in C.RETRY_STATUSES
    if isinstance(error, APIConnectionError):
        # A read timeout means the server has the request and is still computing: sending it again would
        # only double its load. Every other transport failure happened before the server had the request
        # (connect, pool, write) or lost the replica (reset, closed keep-alive), so a retry is safe: every
        # route is a pure computation.
        return not isinstance(error.__cause__, httpx.ReadTimeout)
    return False


def retry_delay(
    error: HdconvError, attempt: int, max_retries: int, rng: random.Random | None = None
) -> float | None:
    """Seconds to wait before retrying after ``error``, or None to raise it.

    Policy (STYLE.md section 6): retry 502 / 503 / 504 and connection errors (not read timeouts), never a
    4xx or a 500. Wait the server's Retry-After when it sent one in (0, MAX_RETRY_AFTER] seconds; give up at
    once when it asks for longer (the hdconv server says 3600 s for a task it has no checkpoint for);
    otherwise wait ``min(INITIAL_RETRY_DELAY * 2**attempt, MAX_RETRY_DELAY)`` scaled by a uniform jitter
    in ``[1 - RETRY_JITTER, 1]`` so that clients that failed together do not come back together.

    Args:
        error: what the attempt raised.
        attempt: 0 for the first retry, 1 for the second, ...
        max_retries: retries allowed in all; None is returned once ``attempt >= max_retries``.
        rng: random source for the jitter (defaults to the ``random`` module).
    """
    if attempt >= max_retries or not _retryable(error):
        return None
    retry_after = None
    if isinstance(error, APIStatusError):
        retry_after = parse_retry_after(error.headers.get("Retry-After"))
    if retry_after is not None and retry_after > C.MAX_RETRY_AFTER:
        return None  # e.g. 3600 s for a task with no checkpoint: the server says a retry now is pointless
    if retry_after is not None and retry_after > 0:
        return retry_after
    backoff = min(C.INITIAL_RETRY_DELAY * 2.0**attempt, C.MAX_RETRY_DELAY)
    return backoff * (1.0 - C.RETRY_JITTER * (rng or random).random())


def not_ready_error(base_url: str, timeout: float, last: str) -> APITimeoutError:
    """The error ``wait_until_ready`` raises when the deadline passes."""
    return APITimeoutError(f"{base_url} not ready after {timeout:g} s (last: {last})")


class Attempts(Generic[T]):
    """The attempts of one logical call under :func:`retry_delay`, without sockets or sleeping.

    The twins send :attr:`request` and report what came back, in this loop (``await`` and an async sleep in
    :class:`AsyncClient`)::

        attempts = Attempts(spec, base_url, max_retries, rng)
        while True:
            try:
                return attempts.result(http.request(**attempts.request))  # parsed, or raises the status error
            except (httpx.TransportError, APIStatusError) as exc:
                sleep(attempts.next_delay(exc))  # seconds, or raises the (wrapped) error: no retry left

    Args:
        spec: the call.
        base_url: the client's base URL (for messages).
        max_retries: the client's retries after the first attempt (0 when ``spec.retry`` is False).
        rng: random source of the backoff jitter.

    Attributes:
        request: keyword arguments of ``httpx.Client.request`` / ``httpx.AsyncClient.request``; one
            ``X-Request-ID`` for the logical call, sent on every attempt: the server logs (and echoes) it, so the
            attempts of a retried call can be found together.
    """

    def __init__(self, spec: RequestSpec[T], base_url: str, max_retries: int, rng: random.Random) -> None:
        self.spec = spec
        self.url = f"{base_url}{spec.path}"
        self.max_retries = max_retries if spec.retry else 0
        self.rng = rng
        self.attempt = 0
        self.request: dict[str, Any] = {
            "method": spec.method, "url": spec.path, "json": spec.json, "files": spec.files, "data": spec.data,
            "headers": {C.REQUEST_ID_HEADER: uuid.uuid4().hex},
        }

    def result(self, response: httpx.Response) -> T:
        """The parsed answer; raises APIStatusError (a subclass by status) or APIResponseError."""
        return handle_response(
            self.spec, response.status_code, response.headers, response.content, response.reason_phrase
        )

    def next_delay(self, failure: httpx.TransportError | APIStatusError) -> float:
        """Seconds to sleep before the next attempt; raises the error (APIConnectionError for a transport
        failure) when it is not retried or no retry is left."""
        error: HdconvError = (
            connection_error(failure, self.url) if isinstance(failure, httpx.TransportError) else failure
        )
        delay = retry_delay(error, self.attempt, self.max_retries, self.rng)
        if delay is None:
            raise error
        self.attempt += 1
        return delay


class ReadinessPoll:
    """Deadline and last answer of ``wait_until_ready``, without sockets or sleeping.

    Args:
        base_url: the client's base URL (for the message).
        timeout: seconds from now to keep polling; connection refused counts as not ready (the server may be
            starting).
    """

    def __init__(self, base_url: str, timeout: float) -> None:
        self.base_url, self.timeout = base_url, timeout
        self.deadline = time.monotonic() + timeout

    def check(self, answer: ReadinessStatus | APIConnectionError) -> ReadinessStatus | None:
        """The status once the server is ready; None to poll again.

        Raises:
            APITimeoutError: not ready, and the deadline has passed.
        """
        if isinstance(answer, APIConnectionError):
            last = answer.message
        else:
            last = f"/readyz answered {answer.status_code}: {answer.detail}"
            if answer.ready:
                return answer
        if time.monotonic() >= self.deadline:
            raise not_ready_error(self.base_url, self.timeout, last)
        return None
