"""``serve(settings)``: run the service under uvicorn; ``python -m service.main`` does so from ``HDCONV_*``.

Shutdown is graceful: on the first SIGINT / SIGTERM :func:`service.app.drain` turns ``/readyz`` 503 and refuses
new inference requests (503) while the server still listens, so a load balancer sees it and stops sending; the
in-flight requests may finish for HDCONV_SHUTDOWN_GRACE_S, and those left are ended with 503 and their queued
work cancelled. Then uvicorn closes the connections, the lifespan's shutdown stops batchers and threads, and
the process exits 0. A second signal stops at once. A startup failure (missing or corrupt checkpoint, failed
warm-up) exits with status 3 after logging why.

uvicorn's ``limit_concurrency`` (HDCONV_LIMIT_CONCURRENCY: connections + requests, beyond which uvicorn itself
answers 503) and keep-alive timeout (HDCONV_KEEPALIVE_TIMEOUT_S) come from the settings.
"""

from __future__ import annotations

import asyncio
import signal
import sys
import threading
from types import FrameType

import uvicorn

from service.app import create_app, drain
from service.observability import configure_logging
from service.settings import Settings

__all__ = ["STARTUP_FAILURE", "main", "serve"]

STARTUP_FAILURE = 3  # uvicorn's own exit status for a failed lifespan startup


def serve(settings: Settings | None = None) -> None:
    """Run the service in the foreground until SIGINT / SIGTERM.

    Args:
        settings: configuration; None reads ``HDCONV_*`` from the environment.

    Raises:
        SystemExit: with status 3 when startup failed (the log says which checkpoint and why).
    """
    settings = settings if settings is not None else Settings()
    configure_logging(settings.log_level)
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        lifespan="on",  # a lifespan failure must stop the server, not be ignored
        log_config=None,  # configure_logging already set the handlers (with request ids)
        access_log=False,  # RequestContextMiddleware writes the access line, with the request id
        # drain() has already waited for the requests; this only bounds closing what is left (idle connections).
        timeout_graceful_shutdown=5,
        limit_concurrency=settings.limit_concurrency,
        # uvicorn annotates int but schedules the timeout with loop.call_later, which takes the float as it is.
        timeout_keep_alive=settings.keepalive_timeout_s,  # type: ignore[arg-type]
        server_header=False,
    )
    server = _DrainingServer(config, app, settings.shutdown_grace_s)

    def request_exit() -> None:
        server.should_exit = True

    app.state.request_exit = request_exit
    if threading.current_thread() is threading.main_thread():
        # uvicorn re-raises a captured SIGINT / SIGTERM once it has shut down gracefully; handled here, that
        # ends the process with status 0 (a finished shutdown) instead of "killed by signal".
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, _exit_after_shutdown)
    server.run()
    if not server.started or app.state.startup_failure:
        raise SystemExit(STARTUP_FAILURE)


class _DrainingServer(uvicorn.Server):
    """uvicorn's server whose first exit signal drains (``service.app.drain``) before the usual shutdown."""

    def __init__(self, config: uvicorn.Config, app, grace_s: float) -> None:
        super().__init__(config)
        self._app, self._grace_s = app, grace_s
        self._loop: asyncio.AbstractEventLoop | None = None
        self._drain: asyncio.Task | None = None

    async def startup(self, sockets=None) -> None:
        self._loop = asyncio.get_running_loop()
        await super().startup(sockets)

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        if self._drain is not None or self._loop is None or not self.started or self.should_exit:
            super().handle_exit(sig, frame)  # a second signal, or one before the server listens: stop now
            return
        self._captured_signals.append(sig)  # uvicorn re-raises it once shut down (exit status 0 below)
        self._loop.call_soon_threadsafe(self._start_drain)

    def _start_drain(self) -> None:
        if self._drain is not None:
            return

        async def drain_then_exit() -> None:
            try:
                await drain(self._app, self._grace_s)
            finally:
                self.should_exit = True

        self._drain = asyncio.get_running_loop().create_task(drain_then_exit())


def _exit_after_shutdown(signum: int, frame: object) -> None:
    raise SystemExit(0)


def main() -> None:
    """Entry point of ``python -m service.main``."""
    try:
        settings = Settings()
    except ValueError as exc:  # pydantic's ValidationError: a bad HDCONV_* variable
        print(f"hdconv: invalid configuration:\n{exc}", file=sys.stderr)
        raise SystemExit(2) from None
    serve(settings)


if __name__ == "__main__":
    main()
