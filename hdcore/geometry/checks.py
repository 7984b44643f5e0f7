"""The one home of the array and argument checks of hdcore's library boundary (geometry and pipelines).

Every check raises :class:`CheckError` (a ``ValueError``) whose message reads ``"<name> must ..., got ..."`` and
whose ``name`` attribute is the argument (or request field) it names, so the service can map it to a 400 naming
that field; a bound on the size (``max_rows``, ``max_columns``) raises :class:`TooMany`, a ``CheckError`` the
service maps to a 413. A check returns the value converted (float64 C-contiguous arrays, floats), so a caller
checks once at its boundary and passes the result inward unchecked.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "DISTORTION_LENGTHS",
    "CheckError",
    "TooMany",
    "array",
    "distortion",
    "intrinsics",
    "matrix",
    "pair",
    "points",
    "points3",
    "positive",
    "probabilities",
    "rotation",
    "transform4",
    "unit_interval",
]

DISTORTION_LENGTHS = (4, 5, 8, 12, 14)  # OpenCV's distortion models: k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]]
_SINGULAR = 1e-12  # |det K| below this times max|K|^3: singular (relative, so pixel and identity K both pass)
_ORTHONORMAL = 1e-6  # |R^T R - I| allowed in a rotation


class CheckError(ValueError):
    """An argument failed its check; ``name`` is the argument (or dotted request field) the message names."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(message)
        self.name = name


class TooMany(CheckError):
    """An array has more rows or columns than a caller's bound (the service's limits: 413).

    Attributes:
        axis: ``"rows"`` or ``"columns"``, the bound that was exceeded.
        limit: the bound.
    """

    def __init__(self, name: str, message: str, *, axis: str, limit: int) -> None:
        super().__init__(name, message)
        self.axis, self.limit = axis, limit


def _shape_text(shape: Sequence[int]) -> str:
    return str([int(n) for n in shape])


def array(
    value,
    name: str,
    *,
    ndim: int = 2,
    columns: int | None = None,
    rows: int | None = None,
    min_rows: int = 0,
    min_columns: int = 0,
    max_rows: int | None = None,
    max_columns: int | None = None,
) -> np.ndarray:
    """``value`` as a finite float64 C-contiguous array of ``ndim`` axes, checked in this order.

    Args:
        value: anything numpy turns into a real array.
        name: the argument or field the messages name (``"source"``, ``"items.0.K1"``).
        ndim: required number of axes (1 or 2).
        columns: required size of the last axis (ndim 2), or None for any.
        rows: required size of the first axis, or None for any.
        min_rows, min_columns: fewest rows / columns accepted.
        max_rows, max_columns: most rows / columns accepted; more raises :class:`TooMany`.

    Returns:
        float64 array of the same shape (no copy when ``value`` already is one).

    Raises:
        CheckError: not real numbers, wrong number of axes, rows or columns, too few rows or columns, NaN or inf
            (the index of the first one in the message).
        TooMany: more rows than ``max_rows`` or columns than ``max_columns``.
    """
    try:
        values = np.asarray(value)
    except (TypeError, ValueError):
        raise CheckError(name, f"{name} must be a numeric array, got {type(value).__name__}") from None
    if values.dtype.kind not in "biuf":
        raise CheckError(name, f"{name} must be real numbers, got dtype {values.dtype}")
    if rows is not None:
        expected = f"[{rows}]" if ndim == 1 else f"[{rows}, {columns if columns is not None else 'D'}]"
    else:
        expected = "[N]" if ndim == 1 else f"[N, {columns if columns is not None else 'D'}]"
    shape = values.shape
    if values.ndim != ndim or (ndim == 2 and columns is not None and shape[1] != columns) or (
        rows is not None and shape[0] != rows
    ):
        raise CheckError(name, f"{name} must have shape {expected}, got {_shape_text(shape)}")
    count = shape[0]
    if max_rows is not None and count > max_rows:
        raise TooMany(name, f"{name} must hold at most {max_rows} rows, got {count}", axis="rows", limit=max_rows)
    if max_columns is not None and ndim == 2 and shape[1] > max_columns:
        raise TooMany(name, f"{name} must have at most {max_columns} columns, got {shape[1]}", axis="columns",
                      limit=max_columns)
    if count < min_rows:
        raise CheckError(name, f"{name} must hold at least {min_rows} rows, got {count}")
    if ndim == 2 and shape[1] < min_columns:
        raise CheckError(name, f"{name} must have shape {expected} with D >= {min_columns}, got {_shape_text(shape)}")
    values = np.ascontiguousarray(values, dtype=np.float64)
    finite = np.isfinite(values)
    if not finite.all():
        bad = np.argwhere(~finite)[0]
        raise CheckError(name, f"{name} must be finite, got NaN or inf at index {bad.tolist()}")
    return values


def points(value, name: str, dimension: int | None = None, *, min_rows: int = 0) -> np.ndarray:
    """``value`` as finite float64 points [N, dimension] (any D >= 1 when ``dimension`` is None)."""
    return array(value, name, columns=dimension, min_rows=min_rows, min_columns=1)


def points3(value, name: str) -> np.ndarray:
    """``value`` as finite float64 [N, 3] points; CheckError naming ``name`` otherwise."""
    return array(value, name, columns=3)


def pair(first: np.ndarray, second: np.ndarray, first_name: str, second_name: str) -> None:
    """Check that two checked row arrays pair row by row (the same N); the message names ``second_name``."""
    if len(first) != len(second):
        raise CheckError(second_name, f"{second_name} must have as many rows as {first_name}, got {len(second)} "
                                      f"and {len(first)}")


def matrix(value, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a finite float64 array of exactly ``shape``."""
    try:
        values = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise CheckError(name, f"{name} must be a numeric array of shape {list(shape)}, got {value!r}") from None
    if values.shape != shape:
        raise CheckError(name, f"{name} must have shape {list(shape)}, got {_shape_text(values.shape)}")
    if not np.all(np.isfinite(values)):
        raise CheckError(name, f"{name} must be finite (no NaN or inf), got {values.tolist()}")
    return values


def transform4(value, name: str) -> np.ndarray:
    """``value`` as a finite float64 [4, 4] matrix; CheckError naming ``name`` otherwise."""
    return matrix(value, name, (4, 4))


def rotation(value, name: str) -> np.ndarray:
    """``value`` as a float64 rotation matrix [3, 3] (orthonormal, det +1)."""
    R = matrix(value, name, (3, 3))
    if not np.allclose(R.T @ R, np.eye(3), atol=_ORTHONORMAL) or np.linalg.det(R) <= 0:
        raise CheckError(name, f"{name} must be a rotation matrix (orthonormal, det +1), got {R.tolist()}")
    return R


def intrinsics(value, name: str = "K") -> np.ndarray:
    """A pinhole intrinsics matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (pixels) as float64 [3, 3].

    Raises:
        CheckError: naming ``name`` if it is not 3x3, not finite, or singular (relative to its scale, so both
            pixel (f ~ 500) and normalized (identity) matrices pass).
    """
    K = matrix(value, name, (3, 3))
    scale = np.abs(K).max()
    if scale == 0 or abs(np.linalg.det(K)) <= _SINGULAR * scale**3:
        raise CheckError(name, f"{name} must be non-singular, got {K.tolist()}")
    return K


def distortion(value, name: str) -> np.ndarray:
    """OpenCV distortion coefficients as finite float64 [L], L one of :data:`DISTORTION_LENGTHS`."""
    coefficients = np.asarray(value, dtype=np.float64).ravel()
    if coefficients.size not in DISTORTION_LENGTHS:
        raise CheckError(name, f"{name} must have 4, 5, 8, 12 or 14 coefficients, got {coefficients.size}")
    if not np.all(np.isfinite(coefficients)):
        raise CheckError(name, f"{name} must be finite (no NaN or inf), got {coefficients.tolist()}")
    return coefficients


def probabilities(value, name: str, count: int) -> np.ndarray:
    """``value`` as float64 [count] probabilities: finite and in [0, 1]."""
    values = np.asarray(value)
    if values.shape != (count,):
        raise CheckError(name, f"{name} must have shape [{count}], got {_shape_text(values.shape)}")
    if values.dtype.kind not in "biuf":
        raise CheckError(name, f"{name} must be real numbers, got dtype {values.dtype}")
    values = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(values)):
        raise CheckError(name, f"{name} must be finite (no NaN or inf), got NaN or inf")
    if np.any((values < 0) | (values > 1)):
        raise CheckError(name, f"{name} must lie in [0, 1], got values in [{values.min():.6g}, {values.max():.6g}]")
    return values


def positive(value, name: str) -> float:
    """``value`` as a finite float > 0; CheckError naming ``name`` otherwise."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise CheckError(name, f"{name} must be a positive number, got {value!r}") from None
    if not (np.isfinite(number) and number > 0):
        raise CheckError(name, f"{name} must be a positive number, got {value!r}")
    return number


def unit_interval(value, name: str) -> float:
    """``value`` as a float in [0, 1] (bools refused); CheckError naming ``name`` otherwise."""
    if isinstance(value, bool):
        raise CheckError(name, f"{name} must be a number in [0, 1], got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise CheckError(name, f"{name} must be a number in [0, 1], got {value!r}") from None
    if not 0.0 <= number <= 1.0:
        raise CheckError(name, f"{name} must be a number in [0, 1], got {value!r}")
    return number
