"""Typed requests and results of the hdconv API (DESIGN.md, HTTP API v1).

Requests (:class:`RegistrationPair`, :class:`EssentialPair`) validate and convert their arrays when they are
built, so a bad argument raises ``ValueError`` naming it before anything is sent. Results are frozen
dataclasses of numpy arrays; ``to_dict()`` turns one into plain JSON-ready Python values for downstream tools.

Conventions (DESIGN.md): ``transform`` is the 4x4 row-major ``T_target_source`` with
``x_target = R @ x_source + t`` in metres; two-view poses are ``x_cam2 = R @ x_cam1 + t`` with
``E = [t]_x R`` and unit-norm ``t``; image points are pixels (x right, y down, origin at the top-left
pixel's centre).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

__all__ = [
    "EssentialPair",
    "EssentialResult",
    "HealthStatus",
    "ModelInfo",
    "ReadinessStatus",
    "RegistrationPair",
    "RegistrationResult",
    "Subspace",
    "SubspaceResult",
    "as_distortion",
    "as_matrix3",
    "as_points",
    "check_option",
    "check_positive",
    "check_probability",
]

_EMPTY: Mapping[str, Any] = MappingProxyType({})
_OPENCV_DISTORTION_LENGTHS = (4, 5, 8, 12, 14)  # the lengths cv2.undistortPoints accepts


# ---------------------------------------------------------------------------------------------------------
# Argument validation (shared by the request types and the client methods)


def as_points(value: Any, name: str, dimension: int | None = None, *, min_dimension: int = 1) -> np.ndarray:
    """Convert ``value`` to a finite 2-D float array, checking its shape.

    Args:
        value: array-like of shape [N, dimension] (any real dtype; nested lists are fine).
        name: argument name used in error messages.
        dimension: required number of columns, or None for any number >= ``min_dimension``.
        min_dimension: smallest accepted number of columns when ``dimension`` is None.

    Returns:
        C-contiguous array [N, D]: float32 when the input was float32 (or float16), else float64, so
        float64 inputs (e.g. georeferenced coordinates in metres) keep their precision on the wire.

    Raises:
        ValueError: naming ``name`` when the value is not numeric, not 2-D, has the wrong number of
            columns, or contains NaN or inf.
    """
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise ValueError(f"{name} must be an array of shape [N, {dimension or 'D'}]: {exc}") from None
    if array.dtype == np.bool_ or not (
        np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)
    ):
        raise ValueError(f"{name} must hold real numbers, got dtype {array.dtype}")
    if array.ndim != 2:
        raise ValueError(f"{name} must have shape [N, {dimension or 'D'}], got shape {tuple(array.shape)}")
    if dimension is not None and array.shape[1] != dimension:
        raise ValueError(f"{name} must have shape [N, {dimension}], got shape {tuple(array.shape)}")
    if dimension is None and array.shape[1] < min_dimension:
        raise ValueError(f"{name} must have at least {min_dimension} columns, got shape {tuple(array.shape)}")
    dtype = np.float32 if array.dtype in (np.float16, np.float32) else np.float64
    array = np.ascontiguousarray(array, dtype=dtype)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, found NaN or inf")
    return array



def _paired_points(
    first: Any, second: Any, names: tuple[str, str], dimension: int, unit: str
) -> tuple[np.ndarray, np.ndarray]:
    """Two point sets [N, dimension] (see :func:`as_points`) with the same N: row i of one pairs with row i of the
    other (``unit``: "correspondence", "match")."""
    a, b = as_points(first, names[0], dimension), as_points(second, names[1], dimension)
    if a.shape[0] != b.shape[0]:
        raise ValueError(
            f"{names[0]} and {names[1]} must have the same number of rows (one {unit} each), "
            f"got {a.shape[0]} and {b.shape[0]}"
        )
    return a, b


def as_matrix3(value: Any, name: str) -> np.ndarray:
    """Convert a camera matrix to a finite float64 [3, 3] array.

    Args:
        value: array-like [3, 3] (pixels), e.g. ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
        name: argument name used in error messages.

    Raises:
        ValueError: naming ``name`` when the shape is not [3, 3] or an entry is NaN or inf.
            (Singularity is the server's check: it answers 400.)
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 3x3 matrix: {exc}") from None
    if array.shape != (3, 3):
        raise ValueError(f"{name} must have shape [3, 3], got shape {tuple(array.shape)}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, found NaN or inf")
    return array


def as_distortion(value: Any, name: str) -> np.ndarray | None:
    """Convert OpenCV distortion coefficients ``(k1, k2, p1, p2[, k3[, k4, k5, k6[, ...]]])`` to float64.

    Args:
        value: None, or array-like of length 4, 5, 8, 12 or 14 (the lengths OpenCV accepts).
        name: argument name used in error messages.

    Returns:
        None when ``value`` is None, else a finite float64 [L] array.

    Raises:
        ValueError: naming ``name`` for another length or a NaN / inf entry.
    """
    if value is None:
        return None
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a list of numbers: {exc}") from None
    if array.size not in _OPENCV_DISTORTION_LENGTHS:
        raise ValueError(f"{name} must have 4, 5, 8, 12 or 14 coefficients (OpenCV), got {array.size}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite, found NaN or inf")
    return array


def check_positive(value: Any, name: str) -> float:
    """Return ``value`` as a float, raising ValueError naming ``name`` unless it is finite and > 0."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number) or number <= 0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return number


def check_probability(value: Any, name: str) -> float | None:
    """Return None for None, else ``value`` as a float, raising ValueError unless 0 <= value <= 1."""
    if value is None:
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}") from None
    if not 0.0 <= number <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return number


def check_count(value: Any, name: str) -> int | None:
    """Return ``value`` (None, or an integer >= 0), raising ValueError naming ``name`` otherwise (bools too)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0):
        raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    return None if value is None else int(value)


def check_flag(value: Any, name: str) -> bool | None:
    """Return ``value`` (None, or a bool), raising ValueError naming ``name`` otherwise (0 and 1 too)."""
    if value is not None and not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be a bool, got {value!r}")
    return None if value is None else bool(value)


def check_option(value: Any, name: str) -> str | None:
    """Return ``value`` (an option name such as an estimator, or None), raising ValueError unless a string."""
    if value is not None and not isinstance(value, str):
        raise ValueError(f"{name} must be a string, got {type(value).__name__}")
    return value


# ---------------------------------------------------------------------------------------------------------
# Requests (one item of a batch; the single-pair methods build the same objects)


@dataclass(frozen=True, eq=False)
class RegistrationPair:
    """One 3D-3D correspondence set for ``/v1/registration/correspondences`` (and its batch variant).

    Attributes:
        source: float [N, 3], metres; row i is paired with ``target[i]``.
        target: float [N, 3], metres.
        voxel_size: quantization size in metres (> 0), e.g. 0.05 for indoor scans.
        estimator: ``"procrustes"`` (server default), ``"ransac"``, ``"fgr"`` or ``"none"``; None: server default.
        threshold: inlier probability threshold in [0, 1]; None: server default (0.5).
        model: checkpoint name; None: the server's registration model.
    """

    source: np.ndarray
    target: np.ndarray
    voxel_size: float
    estimator: str | None = None
    threshold: float | None = None
    model: str | None = None

    def __post_init__(self) -> None:
        source, target = _paired_points(self.source, self.target, ("source", "target"), 3, "correspondence")
        object.__setattr__(self, "source", source)
        object.__setattr__(self, "target", target)
        object.__setattr__(self, "voxel_size", check_positive(self.voxel_size, "voxel_size"))
        object.__setattr__(self, "threshold", check_probability(self.threshold, "threshold"))
        check_option(self.estimator, "estimator")
        check_option(self.model, "model")


@dataclass(frozen=True, eq=False)
class EssentialPair:
    """One set of 2D-2D matches for ``/v1/essential/correspondences`` (and its batch variant).

    Attributes:
        points1: float [N, 2], pixels in image 1 (x right, y down, origin at the top-left pixel's centre).
        points2: float [N, 2], pixels in image 2; row i matches ``points1[i]``.
        K1: float [3, 3] intrinsics of camera 1 (pixels).
        K2: float [3, 3] intrinsics of camera 2; None: the same as ``K1``.
        dist1, dist2: OpenCV distortion coefficients (4, 5, 8, 12 or 14), or None for none.
        estimator: ``"weighted8pt"``, ``"magsac"`` (server default), ``"ransac"``, ``"poselib"`` or
            ``"poselib_prosac"`` (PROSAC in order of probability, the most accurate); None: server default.
        threshold: inlier probability threshold in [0, 1]; None: server default (0.5, or 0.05 for
            ``"poselib_prosac"``).
        model: checkpoint name; None: the server's essential model.
        min_confident: the server runs the estimator only where at least this many matches have probability
            >= 0.5, else answers no estimate at once (for pipelines that discard weak pairs anyway); None: the
            server's default (0: always).
        confident_search: where the server's full search would run and 32 to half of the predicted inliers
            have probability >= 0.5, it searches those alone (faster on match sets padded with doubtful matches,
            for SfM pipelines); None: the server's default (False: one search on every predicted inlier).
    """

    points1: np.ndarray
    points2: np.ndarray
    K1: np.ndarray
    K2: np.ndarray | None = None
    dist1: np.ndarray | None = None
    dist2: np.ndarray | None = None
    estimator: str | None = None
    threshold: float | None = None
    model: str | None = None
    min_confident: int | None = None
    confident_search: bool | None = None

    def __post_init__(self) -> None:
        points1, points2 = _paired_points(self.points1, self.points2, ("points1", "points2"), 2, "match")
        object.__setattr__(self, "points1", points1)
        object.__setattr__(self, "points2", points2)
        object.__setattr__(self, "K1", as_matrix3(self.K1, "K1"))
        object.__setattr__(self, "K2", None if self.K2 is None else as_matrix3(self.K2, "K2"))
        object.__setattr__(self, "dist1", as_distortion(self.dist1, "dist1"))
        object.__setattr__(self, "dist2", as_distortion(self.dist2, "dist2"))
        object.__setattr__(self, "threshold", check_probability(self.threshold, "threshold"))
        check_option(self.estimator, "estimator")
        check_option(self.model, "model")
        object.__setattr__(self, "min_confident", check_count(self.min_confident, "min_confident"))
        object.__setattr__(self, "confident_search", check_flag(self.confident_search, "confident_search"))


# ---------------------------------------------------------------------------------------------------------
# Results


def _plain(value: Any) -> Any:
    """numpy arrays / scalars and mappings -> JSON-ready lists, floats, ints and dicts."""
    if isinstance(value, _Result):
        return value.to_dict()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(key): _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    return value


class _Result:
    """Mixin: ``to_dict()`` for the frozen result dataclasses."""

    def to_dict(self) -> dict[str, Any]:
        """Plain Python values (lists, floats, ints, str, None), ready for ``json.dumps``.

        Fields keep their API names; ``extra`` (fields this client version does not know) is merged in.
        """
        out: dict[str, Any] = {}
        for item in dataclasses.fields(self):  # type: ignore[arg-type]
            if item.name != "extra":
                out[item.name] = _plain(getattr(self, item.name))
        for key, value in getattr(self, "extra", _EMPTY).items():
            out.setdefault(key, _plain(value))
        return out


@dataclass(frozen=True, eq=False)
class RegistrationResult(_Result):
    """Answer of the registration routes.

    Attributes:
        transform: float64 [4, 4] ``T_target_source`` (metres), or None when nothing could be estimated.
        num_inliers: number I of correspondences the estimate kept.
        inliers: int64 [I] indices of the correspondences with probability >= threshold, in input order
            (of ``correspondences`` for the point-cloud route), or None when the server did not send them.
        inlier_probability: float [N] per input correspondence (correspondence route); for the point-cloud
            route, per match in ``correspondences`` when the server sends it, else None.
        reason: why ``transform`` is None (server's text), else None.
        num_correspondences: matches the point-cloud route found (None for the correspondence route).
        correspondences: int64 [C, 2] (source index, target index) of those matches, or None.
        model: name of the checkpoint used.
        timing_ms: milliseconds per stage and ``"total"``.
        extra: response fields this client version does not know, as decoded JSON.
    """

    transform: np.ndarray | None
    num_inliers: int
    inliers: np.ndarray | None = None
    inlier_probability: np.ndarray | None = None
    reason: str | None = None
    num_correspondences: int | None = None
    correspondences: np.ndarray | None = None
    model: str | None = None
    timing_ms: Mapping[str, float] = field(default_factory=lambda: _EMPTY)
    extra: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)

    @property
    def rotation(self) -> np.ndarray | None:
        """float64 [3, 3] R of ``transform`` (None when there is no transform)."""
        return None if self.transform is None else self.transform[:3, :3]

    @property
    def translation(self) -> np.ndarray | None:
        """float64 [3] t of ``transform`` in metres (None when there is no transform)."""
        return None if self.transform is None else self.transform[:3, 3]


@dataclass(frozen=True, eq=False)
class EssentialResult(_Result):
    """Answer of the essential-matrix routes.

    Attributes:
        essential: float64 [3, 3] ``E = [t]_x R`` (``u2^T E u1 = 0`` on normalized coordinates), or None.
        rotation: float64 [3, 3] R with ``x_cam2 = R @ x_cam1 + t``, or None.
        translation: float64 [3] unit-norm t, or None.
        num_inliers: number I of matches the estimate kept.
        inliers: int64 [I] indices of the matches with probability >= threshold, in input order
            (of ``points1`` / ``points2`` for the image route), or None when the server did not send them.
        inlier_probability: float [N] per input match (per found match for the image route), or None.
        verified_inliers: int64 [V] indices of the ``inliers`` within the ground-truth labels' epipolar distance
            of ``essential`` (squared symmetric distance < 1e-4, normalized units): the pipeline's inlier
            classification; None when the server did not send them.
        reason: why the estimate is None (server's text), else None.
        num_correspondences: matches the image route found (None for the correspondence route).
        descriptor: the keypoint descriptors the image route matched (``"sift"`` or ``"rootsift"``), else None.
        points1, points2: float [C, 2] pixels of the matches the image route used, or None.
        model: name of the checkpoint used.
        timing_ms: milliseconds per stage and ``"total"``.
        extra: response fields this client version does not know, as decoded JSON.
    """

    essential: np.ndarray | None
    rotation: np.ndarray | None
    translation: np.ndarray | None
    num_inliers: int
    inliers: np.ndarray | None = None
    inlier_probability: np.ndarray | None = None
    verified_inliers: np.ndarray | None = None
    reason: str | None = None
    num_correspondences: int | None = None
    descriptor: str | None = None
    points1: np.ndarray | None = None
    points2: np.ndarray | None = None
    model: str | None = None
    timing_ms: Mapping[str, float] = field(default_factory=lambda: _EMPTY)
    extra: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)


@dataclass(frozen=True, eq=False)
class Subspace(_Result):
    """A line (k = 1) or plane (k = 2) in D dimensions: ``{origin + basis.T @ s : s in R^k}``.

    Attributes:
        origin: float64 [D], a point on the subspace.
        basis: float64 [k, D], orthonormal rows spanning its directions.
    """

    origin: np.ndarray
    basis: np.ndarray


@dataclass(frozen=True, eq=False)
class SubspaceResult(_Result):
    """Answer of ``/v1/subspace/detect``.

    Attributes:
        inlier_probability: float [N], probability that each input point lies on the subspace.
        inliers: int64 [I] indices with probability >= threshold.
        num_inliers: I.
        subspace: the fitted line or plane, or None when fewer than k + 1 inliers were found.
        reason: why ``subspace`` is None (server's text), else None.
        model: name of the checkpoint used.
        timing_ms: milliseconds per stage and ``"total"``.
        extra: response fields this client version does not know, as decoded JSON.
    """

    inlier_probability: np.ndarray
    inliers: np.ndarray
    num_inliers: int
    subspace: Subspace | None
    reason: str | None = None
    model: str | None = None
    timing_ms: Mapping[str, float] = field(default_factory=lambda: _EMPTY)
    extra: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)


@dataclass(frozen=True, eq=False)
class ModelInfo(_Result):
    """One loaded model, as ``/v1/models`` lists it (from its checkpoint metadata).

    Attributes:
        name: checkpoint name (pass it as ``model=`` to pick it).
        task: ``"line"``, ``"plane"``, ``"registration"`` or ``"essential"``.
        dimension: spatial dimension D of the network.
        kernel: kernel description from the metadata (size / region), as the server sends it.
        channels: channel widths, as the server sends them.
        num_parameters: number of trainable parameters.
        sha256: sha256 of the weights file.
        training: training data spec, seed, steps, wall time.
        metrics: validation metrics.
        estimator_thresholds: essential models: estimator name -> the inlier-probability threshold the server
            uses when a request sends none (empty where the model sets none).
        estimator_search_inliers: essential models: PoseLib estimator name -> inliers E each of the server's two
            subset searches is sized for (empty: one search on every match).
        estimator_refine_probability: essential models: PoseLib estimator name -> the inlier probability at or
            above which the consensus matches enter the server's final refinement of the pose (empty: none).
        descriptor: essential models: the keypoint descriptors of the training matches (``"sift"`` or
            ``"rootsift"``), which ``/v1/essential/images`` computes for it unless a request names one; None where
            the metadata names none (SIFT).
        extra: other metadata fields.
    """

    name: str
    task: str
    dimension: int | None = None
    kernel: Any = None
    channels: Any = None
    num_parameters: int | None = None
    sha256: str | None = None
    training: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)
    metrics: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)
    estimator_thresholds: Mapping[str, float] = field(default_factory=lambda: _EMPTY)
    estimator_search_inliers: Mapping[str, int] = field(default_factory=lambda: _EMPTY)
    estimator_refine_probability: Mapping[str, float] = field(default_factory=lambda: _EMPTY)
    descriptor: str | None = None
    extra: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)


@dataclass(frozen=True, eq=False)
class HealthStatus(_Result):
    """Answer of ``/healthz`` (liveness).

    Attributes:
        status: ``"ok"`` while the process serves.
        extra: other fields of the body.
    """

    status: str
    extra: Mapping[str, Any] = field(default_factory=lambda: _EMPTY)

    @property
    def ok(self) -> bool:
        """True when ``status == "ok"``."""
        return self.status == "ok"


@dataclass(frozen=True, eq=False)
class ReadinessStatus(_Result):
    """Answer of ``/readyz``: 200 once every checkpoint is loaded and warmed up, 503 before.

    Attributes:
        ready: True for a 200.
        status_code: 200 or 503.
        detail: the decoded body (e.g. which models are loaded), as the server sends it.
    """

    ready: bool
    status_code: int
    detail: Any = None
