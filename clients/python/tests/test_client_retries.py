"""Retries: the pure policy of hdconv_client._retry, and the retry timeline of Client and AsyncClient against
httpx.MockTransport (the only use of mocks here).

The sleeps are recorded instead of slept, so these tests are instant and assert the exact delays.
"""

from __future__ import annotations

import asyncio
import random

import httpx
import numpy as np
import pytest

import hdconv_client._async as async_module
import hdconv_client._sync as sync_module
from hdconv_client import (
    APIConnectionError,
    APIStatusError,
    APITimeoutError,
    AsyncClient,
    BadRequestError,
    Client,
    InternalServerError,
    ReadinessStatus,
    ServiceUnavailableError,
    _responses,
    _retry,
)
from hdconv_client import _constants as C

HEALTHY = {
    "model": "m",
    "inlier_probability": [0.9, 0.8, 0.7],
    "inliers": [0, 1, 2],
    "num_inliers": 3,
    "transform": np.eye(4).tolist(),
    "reason": None,
    "timing_ms": {"total": 1.0},
}
SOURCE = np.eye(3)


def _timeline(*responses):
    """A handler answering the given (status, headers, json) in order; records each request."""
    seen: list[httpx.Request] = []
    queue = list(responses)

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        item = queue.pop(0)
        if isinstance(item, Exception):
            raise item
        status, headers, body = item
        return httpx.Response(status, headers=headers, json=body)

    return handler, seen


@pytest.fixture
def sleeps(monkeypatch):
    recorded: list[float] = []
    monkeypatch.setattr(sync_module, "_sleep", recorded.append)

    async def fake_async_sleep(seconds: float) -> None:
        recorded.append(seconds)

    monkeypatch.setattr(async_module, "_sleep", fake_async_sleep)
    return recorded


def _register(client: Client):
    return client.registration_correspondences(SOURCE, SOURCE, voxel_size=0.1)


class TestSyncRetryTimeline:
    def test_503_503_200_honours_retry_after(self, sleeps):
        handler, seen = _timeline(
            (503, {"Retry-After": "2"}, {"detail": "queue full"}),
            (503, {"Retry-After": "1"}, {"detail": "queue full"}),
            (200, {}, HEALTHY),
        )
        with Client("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
            result = _register(client)
        assert len(seen) == 3 and sleeps == [2.0, 1.0]
        np.testing.assert_array_equal(result.transform, np.eye(4))
        # every attempt sends the same body under the same request id
        assert seen[0].content == seen[1].content == seen[2].content
        assert len({request.headers["X-Request-ID"] for request in seen}) == 1

    def test_503_after_max_retries_raises_with_retry_after(self, sleeps):
        handler, seen = _timeline(
            *[(503, {"Retry-After": "1", "X-Request-ID": f"r{i}"}, {"detail": "busy"}) for i in range(3)]
        )
        with (
            Client("http://hdconv.test", transport=httpx.MockTransport(handler), max_retries=2) as client,
            pytest.raises(ServiceUnavailableError) as info,
        ):
            _register(client)
        assert len(seen) == 3 and sleeps == [1.0, 1.0]
        assert (
            info.value.retry_after == 1.0 and info.value.request_id == "r2" and info.value.message == "busy"
        )

    def test_502_and_504_retried_with_backoff(self, sleeps):
        handler, seen = _timeline((502, {}, None), (504, {}, None), (200, {}, HEALTHY))
        with Client("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
            _register(client)
        assert len(seen) == 3
        assert 0.375 <= sleeps[0] <= 0.5 and 0.75 <= sleeps[1] <= 1.0  # 0.5 s, 1 s, each with <= 25 % jitter

    @pytest.mark.parametrize(("status", "kind"), [(400, BadRequestError), (500, InternalServerError)])
    def test_4xx_and_500_are_not_retried(self, sleeps, status, kind):
        handler, seen = _timeline((status, {"X-Request-ID": "abc"}, {"detail": "source: found NaN"}))
        with (
            Client("http://hdconv.test", transport=httpx.MockTransport(handler)) as client,
            pytest.raises(kind) as info,
        ):
            _register(client)
        assert len(seen) == 1 and sleeps == []
        assert info.value.message == "source: found NaN" and info.value.request_id == "abc"

    def test_connection_error_retried_then_succeeds(self, sleeps):
        handler, seen = _timeline(httpx.ConnectError("refused"), (200, {}, HEALTHY))
        with Client("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
            _register(client)
        assert len(seen) == 2 and len(sleeps) == 1

    def test_read_timeout_not_retried(self, sleeps):
        handler, seen = _timeline(httpx.ReadTimeout("slow"))
        with (
            Client("http://hdconv.test", transport=httpx.MockTransport(handler)) as client,
            pytest.raises(APITimeoutError),
        ):
            _register(client)
        assert len(seen) == 1 and sleeps == []

    def test_max_retries_zero_disables_retrying(self, sleeps):
        handler, seen = _timeline((503, {"Retry-After": "1"}, {"detail": "busy"}))
        with (
            Client("http://hdconv.test", transport=httpx.MockTransport(handler), max_retries=0) as client,
            pytest.raises(ServiceUnavailableError),
        ):
            _register(client)
        assert len(seen) == 1 and sleeps == []

    def test_ready_503_is_an_answer_not_retried(self, sleeps):
        handler, seen = _timeline((503, {"Retry-After": "1"}, {"status": "warming"}))
        with Client("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
            status = client.ready()
        assert status.ready is False and len(seen) == 1 and sleeps == []


class TestAsyncRetryTimeline:
    def test_503_503_200_honours_retry_after(self, sleeps):
        handler, seen = _timeline(
            (503, {"Retry-After": "2"}, {"detail": "queue full"}),
            (503, {"Retry-After": "1"}, {"detail": "queue full"}),
            (200, {}, HEALTHY),
        )

        async def run():
            async with AsyncClient("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
                return await client.registration_correspondences(SOURCE, SOURCE, voxel_size=0.1)

        result = asyncio.run(run())
        assert len(seen) == 3 and sleeps == [2.0, 1.0] and result.num_inliers == 3

    def test_400_not_retried(self, sleeps):
        handler, seen = _timeline((400, {}, {"detail": "K1 is singular"}))

        async def run():
            async with AsyncClient("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
                await client.registration_correspondences(SOURCE, SOURCE, voxel_size=0.1)

        with pytest.raises(BadRequestError, match="K1 is singular"):
            asyncio.run(run())
        assert len(seen) == 1 and sleeps == []

    def test_connection_errors_exhaust_retries(self, sleeps):
        handler, seen = _timeline(*[httpx.ConnectError("refused")] * 3)

        async def run():
            async with AsyncClient("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
                await client.models()

        with pytest.raises(APIConnectionError, match="refused"):
            asyncio.run(run())
        assert len(seen) == 3 and len(sleeps) == 2


def _status(status: int, retry_after: str | None = None) -> APIStatusError:
    headers = httpx.Headers({"Retry-After": retry_after} if retry_after else {})
    return _responses.error_from_response(status, headers, b"")


class TestRetryDelay:
    @pytest.mark.parametrize("status", [400, 401, 404, 413, 422, 500])
    def test_never_retries_4xx_or_500(self, status):
        assert _retry.retry_delay(_status(status), 0, 5) is None

    @pytest.mark.parametrize("status", [502, 503, 504])
    def test_retries_gateway_and_unavailable(self, status):
        assert _retry.retry_delay(_status(status), 0, 5) is not None

    def test_honours_retry_after(self):
        assert _retry.retry_delay(_status(503, "7"), 0, 5) == 7.0

    def test_retry_after_beyond_cap_is_not_retried(self):
        assert _retry.retry_delay(_status(503, str(C.MAX_RETRY_AFTER + 1)), 0, 5) is None

    def test_zero_retry_after_falls_back_to_backoff(self):
        delay = _retry.retry_delay(_status(503, "0"), 0, 5)
        assert (1 - C.RETRY_JITTER) * C.INITIAL_RETRY_DELAY <= delay <= C.INITIAL_RETRY_DELAY

    @pytest.mark.parametrize("attempt", [0, 1, 2, 3, 4, 5, 8])
    def test_backoff_doubles_up_to_cap_with_jitter(self, attempt):
        nominal = min(C.INITIAL_RETRY_DELAY * 2**attempt, C.MAX_RETRY_DELAY)
        delay = _retry.retry_delay(_status(502), attempt, 10, random.Random(attempt))
        assert nominal * (1 - C.RETRY_JITTER) <= delay <= nominal

    def test_stops_after_max_retries(self):
        assert _retry.retry_delay(_status(503, "1"), 2, 2) is None

    def test_connection_errors_are_retried(self):
        error = _responses.connection_error(httpx.ConnectError("refused"), "http://x")
        assert isinstance(error, APIConnectionError) and _retry.retry_delay(error, 0, 2) is not None

    def test_read_timeout_is_not_retried(self):
        error = _responses.connection_error(httpx.ReadTimeout("slow"), "http://x")
        assert isinstance(error, APITimeoutError) and _retry.retry_delay(error, 0, 2) is None

    def test_connect_timeout_is_retried(self):
        error = _responses.connection_error(httpx.ConnectTimeout("slow"), "http://x")
        assert isinstance(error, APITimeoutError) and _retry.retry_delay(error, 0, 2) is not None


class TestReadinessPoll:
    def test_ready_answer_is_returned(self):
        status = ReadinessStatus(ready=True, status_code=200, detail={"status": "ready"})
        assert _retry.ReadinessPoll("http://x", 0.0).check(status) is status

    def test_not_ready_before_the_deadline_polls_again(self):
        poll = _retry.ReadinessPoll("http://x", 60.0)
        assert poll.check(ReadinessStatus(ready=False, status_code=503, detail="loading")) is None
        assert poll.check(APIConnectionError("refused")) is None

    def test_after_the_deadline_names_the_last_answer(self):
        poll = _retry.ReadinessPoll("http://x", 0.0)
        with pytest.raises(APITimeoutError, match=r"http://x not ready after 0 s \(last: /readyz answered 503"):
            poll.check(ReadinessStatus(ready=False, status_code=503, detail="loading"))
        with pytest.raises(APITimeoutError, match=r"last: refused"):
            poll.check(APIConnectionError("refused"))


class TestWaitUntilReadyTimeline:
    def test_sync_and_async_poll_until_200(self):
        def answers():
            return _timeline((503, {}, {"status": "loading"}), httpx.ConnectError("refused"), (200, {}, {"status": "ready"}))

        handler, seen = answers()
        with Client("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
            assert client.wait_until_ready(timeout=30, interval=0).ready
        assert len(seen) == 3

        async def run():
            handler, seen = answers()
            async with AsyncClient("http://hdconv.test", transport=httpx.MockTransport(handler)) as client:
                status = await client.wait_until_ready(timeout=30, interval=0)
            return status, seen

        status, seen = asyncio.run(run())
        assert status.ready and len(seen) == 3
