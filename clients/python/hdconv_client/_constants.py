"""Every default of the hdconv client, named once, with its unit.

The retry numbers follow openai-python's (`INITIAL_RETRY_DELAY`, `MAX_RETRY_DELAY`): short enough that a
pipeline barely notices one full queue, long enough that a fleet of clients backs off a busy replica.
"""

from __future__ import annotations

__all__ = [
    "API_KEY_HEADER",
    "COLMAP_BATCH_SIZE",
    "COLMAP_CONFIDENT_SEARCH",
    "COLMAP_MAX_ERROR",
    "COLMAP_MAX_PAIRS_IN_FLIGHT",
    "COLMAP_MIN_CONFIDENT",
    "COLMAP_MIN_INLIERS",
    "DEFAULT_ARRAY_ENCODING",
    "DEFAULT_BASE_URL",
    "DEFAULT_CONNECT_TIMEOUT",
    "DEFAULT_MAX_IN_FLIGHT",
    "DEFAULT_MAX_RETRIES",
    "DEFAULT_TIMEOUT",
    "ENV_API_KEY",
    "ENV_URL",
    "INITIAL_RETRY_DELAY",
    "MAX_RETRY_AFTER",
    "MAX_RETRY_DELAY",
    "REQUEST_ID_HEADER",
    "RETRY_JITTER",
    "RETRY_STATUSES",
]

DEFAULT_BASE_URL = "http://127.0.0.1:8000"  # `hdconv serve`'s default host and port (DESIGN.md)
ENV_URL = "HDCONV_URL"  # read by the CLI only: the SDK never reads the environment on its own
ENV_API_KEY = "HDCONV_API_KEY"  # same name as the server's setting, so one export configures both

# The server accepts either `Authorization: Bearer <key>` or `X-API-Key: <key>`; both are sent so that a
# gateway in front of it that expects one convention, and strips the other, still forwards the key.
API_KEY_HEADER = "X-API-Key"
REQUEST_ID_HEADER = "X-Request-ID"

DEFAULT_TIMEOUT = (
    120.0  # seconds per request (read/write/pool): a 1M-point cloud pair takes tens of seconds on CPU
)
DEFAULT_CONNECT_TIMEOUT = 5.0  # seconds to open a connection: a dead host should fail fast and be retried
DEFAULT_MAX_RETRIES = 2  # retries after the first attempt, so at most 3 attempts
INITIAL_RETRY_DELAY = 0.5  # seconds before the first retry when the server gives no Retry-After
MAX_RETRY_DELAY = 8.0  # seconds: cap of the exponential backoff 0.5, 1, 2, 4, 8
MAX_RETRY_AFTER = 120.0  # seconds: a longer Retry-After means "not soon": the error is raised, not retried
RETRY_JITTER = 0.25  # fraction: backoff delays are scaled by a uniform factor in [1 - 0.25, 1]

# 503: queue full or not ready (the server says so with Retry-After); 502 / 504: a proxy or load
# balancer in front lost the replica. Never 4xx (the same body fails again) and never 500 (a bug).
RETRY_STATUSES = frozenset({502, 503, 504})

DEFAULT_ARRAY_ENCODING = "base64"  # "base64" | "list": how arrays travel in both directions
DEFAULT_MAX_IN_FLIGHT = 4  # concurrent requests of the batch helpers: one replica's default batcher window

# `colmap verify` (hdconv_client.colmap and its command line; named here because the command line must not import
# that module, which needs the colmap extra).
COLMAP_MIN_INLIERS = 15  # COLMAP's TwoViewGeometryOptions.min_num_inliers
# Pixels. COLMAP's own TwoViewGeometryOptions.ransac.max_error is 4, for the consensus set of a model it fitted to
# those very inliers; the service's E is fitted at a tighter threshold (~1-2 px), and 4 px around it dropped true
# matches the mapper needed. Chosen on a rendered tuning sequence (benchmarks/sfm.py's generator, seed 1), where 4 px
# gave a broken reconstruction (relative-rotation error 39 deg) and 8 px 0.038 deg (COLMAP 0.052); docs/results/sfm.md.
COLMAP_MAX_ERROR = 8.0
# The service runs no estimator on a pair whose matches hold fewer than this many with probability >= 0.5 (its
# min_confident): on pairs without a geometry, where the network is confident about almost nothing, PoseLib's search
# would run to its 10,000-hypothesis cap. Chosen among 0 / 3 / 5 / 8 / 12 / 15 on four rendered sequences (seeds 0,
# 1, 5, 6; all alike up to 12, 15 worse on seeds 0 and 6) and the 276 throughput pairs padded to 2,000 matches
# (colmap verify 14.6 / 22.5 / 25.4 pairs/s at 0 / 3 / 8, alternated runs); docs/results/sfm.md, 2026-12-25.
COLMAP_MIN_CONFIDENT = 8
# The service searches a pair's confident matches alone where its full search would run and 32 to half of the
# predicted inliers have probability >= 0.5 (its confident_search): pairs seen from far apart carry 90-180 true
# matches among the 820-1,080 that PROSAC is given, and the full search runs to its hypothesis cap on them. colmap
# verify of the first 64 padded throughput pairs: 19.9 -> 29.2 pairs/s (alternated runs); the benchmark sequence's
# reconstruction unchanged, seed 6's wide-baseline steps 0.073 -> 0.078 deg; docs/results/sfm.md, 2026-12-25 17:00.
COLMAP_CONFIDENT_SEARCH = True
COLMAP_BATCH_SIZE = 8  # pairs per /batch request: one batched network forward on the server
# Three batch requests at once: with the service's two model threads, one forward per request can run while the
# third request is sent and answered (colmap verify of the 35 overlapping throughput pairs, alternated runs: medians
# 18.9 / 24.5 / 22.5 pairs/s at 16 / 24 / 32; docs/results/sfm.md, 2026-12-25).
COLMAP_MAX_PAIRS_IN_FLIGHT = 24

VERSION = "0.1.0"  # of this client package; sent in User-Agent
