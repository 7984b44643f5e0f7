"""Arrays on the wire (DESIGN.md): ``{"dtype", "shape", "data"}`` with base64 of the C-order little-endian bytes,
or nested lists; pure functions, no I/O.
"""

from __future__ import annotations

import base64
import binascii
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["ENCODINGS", "WIRE_DTYPES", "check_encoding", "decode_array", "encode_array"]

WIRE_DTYPES: dict[str, np.dtype[Any]] = {  # DESIGN.md allows float32 / float64; integer indices are accepted should a server send them
    "float32": np.dtype("<f4"),
    "float64": np.dtype("<f8"),
    "int32": np.dtype("<i4"),
    "int64": np.dtype("<i8"),
}
ENCODINGS = ("base64", "list")


def check_encoding(encoding: str) -> str:
    """Return ``encoding`` if it is ``"base64"`` or ``"list"``, else raise ValueError naming array_encoding."""
    if encoding not in ENCODINGS:
        raise ValueError(f"array_encoding must be 'base64' or 'list', got {encoding!r}")
    return encoding


def encode_array(array: np.ndarray, encoding: str) -> Any:
    """Encode a float32 / float64 array for a request body.

    Args:
        array: float32 or float64 array of any shape (already validated, e.g. by ``as_points``).
        encoding: ``"base64"``: ``{"dtype", "shape", "data"}`` with the base64 of the C-order little-endian
            bytes (DESIGN.md), about 4x smaller than decimal text and exact; ``"list"``: nested lists.

    Returns:
        A JSON-ready value (dict or nested lists).
    """
    if encoding == "list":
        return array.tolist()
    name = "float32" if array.dtype == np.float32 else "float64"
    little = np.ascontiguousarray(array, dtype=WIRE_DTYPES[name])  # byte-swaps big-endian input
    return {
        "dtype": name,
        "shape": list(little.shape),
        "data": base64.b64encode(little.tobytes()).decode("ascii"),
    }


def decode_array(value: Any, name: str, dtype: Any = np.float64) -> np.ndarray:
    """Decode an array field of a response: nested lists or a DESIGN.md encoded array.

    Args:
        value: nested lists / numbers, or ``{"dtype": "float32" | "float64", "shape": [...], "data": base64}``.
        name: field name used in error messages.
        dtype: numpy dtype of the returned array (float64 for geometry, int64 for indices, ...).

    Returns:
        A new, writable, C-contiguous array of ``dtype``.

    Raises:
        ValueError: naming ``name`` when the encoded form is inconsistent (unknown dtype, bad base64, byte
            count not matching the shape).
    """
    if isinstance(value, Mapping):
        if value.get("dtype") not in WIRE_DTYPES:
            raise ValueError(f"{name}: unsupported encoded dtype {value.get('dtype')!r} (float32 | float64)")
        try:
            wire = WIRE_DTYPES[value["dtype"]]
            shape = tuple(int(size) for size in value["shape"])
            raw = base64.b64decode(value["data"], validate=True)
        except KeyError as exc:
            raise ValueError(
                f"{name}: encoded array needs dtype (float32 | float64), shape and data: {exc}"
            ) from None
        except (TypeError, ValueError, binascii.Error) as exc:
            raise ValueError(f"{name}: invalid encoded array: {exc}") from None
        expected = math.prod(shape) * wire.itemsize
        if len(raw) != expected or any(size < 0 for size in shape):
            raise ValueError(
                f"{name}: shape {list(shape)} needs {expected} bytes of {value['dtype']}, got {len(raw)}"
            )
        return (
            np.frombuffer(raw, dtype=wire).reshape(shape).astype(dtype)
        )  # astype copies: writable, native order
    try:
        return np.array(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array: {exc}") from None
