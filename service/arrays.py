"""Arrays on the wire: nested JSON lists or ``{"dtype", "shape", "data"}`` base64 (DESIGN.md), both ways.

Request fields are typed with the ``Array*`` aliases below: pydantic hands the raw JSON value to
:func:`parse_array`, which builds one numpy array without validating element by element (what makes base64 fast
and lists tolerable), and the OpenAPI document still shows both accepted forms. Structure errors (ragged lists,
strings, bad base64, shape not matching the data) are 422s naming the field; *values* (NaN, inf, the number of
rows and columns) are checked once by the route, with the pipelines' checks (:func:`check_array`, or a pipeline's
validated input such as ``Correspondences.checked``), a 400 or 413 naming the field.
"""

from __future__ import annotations

import base64
import binascii
import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, Field, PlainValidator

from hdcore.pipelines import checks
from service.errors import check_failure

__all__ = [
    "Array1D",
    "Array2D",
    "ArrayEncoding",
    "ArrayOut",
    "EncodedArray",
    "check_array",
    "encode_array",
    "parse_array",
]

_DTYPES: dict[str, np.dtype] = {"float32": np.dtype("<f4"), "float64": np.dtype("<f8")}
_MAX_NDIM = 8  # more than any contract field needs; bounds the work of a hostile shape


class EncodedArray(BaseModel):
    """An array as the base64 of its C-order little-endian bytes."""

    dtype: Literal["float32", "float64"]
    shape: list[Annotated[int, Field(ge=0)]] = Field(max_length=_MAX_NDIM)
    data: str = Field(description="base64 (RFC 4648, standard alphabet, padded) of the C-order little-endian bytes")


ArrayEncoding = Literal["list", "base64"]


def _decode(value: dict[str, Any]) -> np.ndarray:
    encoded = EncodedArray.model_validate(value)
    try:
        raw = base64.b64decode(encoded.data, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise ValueError(f"data is not valid base64 ({exc})") from None
    dtype = _DTYPES[encoded.dtype]
    count = math.prod(encoded.shape)
    if len(raw) != count * dtype.itemsize:
        raise ValueError(
            f"data holds {len(raw)} bytes but shape {encoded.shape} of {encoded.dtype} needs {count * dtype.itemsize}"
        )
    # bytearray: a writable copy, since pipelines (Open3D) may need to write to their inputs.
    return np.frombuffer(bytearray(raw), dtype=dtype).reshape(encoded.shape)


def parse_array(value: Any) -> np.ndarray:
    """Turn a JSON array value into a numpy array.

    Args:
        value: nested lists of numbers (rectangular), or a mapping ``{"dtype": "float32" | "float64",
            "shape": [...], "data": "<base64>"}``.

    Returns:
        float64 array for lists (ints are widened), the declared dtype for encoded arrays (read-only view of
        the decoded bytes). Values are not checked here; see :func:`check_array`.

    Raises:
        ValueError: not a list or encoded array, ragged, non-numeric, bad base64, or data not matching shape.
            pydantic reports it as a 422 at the field's location.
    """
    if isinstance(value, dict):
        try:
            return _decode(value)
        except ValueError as exc:  # pydantic's ValidationError is a ValueError too
            raise ValueError(f"invalid encoded array: {_short(exc)}") from None
    if not isinstance(value, list):
        # ValueError, not TypeError: pydantic reports only ValueError / AssertionError as a 422.
        raise ValueError(f"expected nested lists of numbers or an encoded array, got {type(value).__name__}")  # noqa: TRY004
    try:
        # No dtype: strings, None and bools would be coerced silently by dtype=float; detect them instead.
        array = np.asarray(value)
    except (ValueError, TypeError, OverflowError):
        raise ValueError("nested lists must be rectangular (every row the same length)") from None
    if array.size == 0:
        return np.zeros(array.shape, dtype=np.float64)
    if array.dtype.kind not in "iuf":
        raise ValueError("array entries must all be numbers")
    return array.astype(np.float64, copy=False)


def _short(exc: Exception) -> str:
    text = str(exc).replace("\n", " ")
    return text if len(text) < 300 else text[:300] + "..."


_ARRAY_SCHEMA_2D = list[list[float]] | EncodedArray
_ARRAY_SCHEMA_1D = list[float] | EncodedArray

Array2D = Annotated[np.ndarray, PlainValidator(parse_array, json_schema_input_type=_ARRAY_SCHEMA_2D)]
"""Request field holding a matrix ([N, C] points, 3x3 K): nested lists or an encoded array."""

Array1D = Annotated[np.ndarray, PlainValidator(parse_array, json_schema_input_type=_ARRAY_SCHEMA_1D)]
"""Request field holding a vector (distortion coefficients): a list or an encoded array."""

ArrayOut = list[Any] | EncodedArray
"""Response field type: nested lists (``"array_encoding": "list"``) or an encoded array (``"base64"``)."""


def encode_array(array: np.ndarray, encoding: ArrayEncoding, *, dtype: str = "float64") -> ArrayOut:
    """Encode an array for a response.

    Args:
        array: any real array.
        encoding: ``"list"`` (nested lists) or ``"base64"`` ({dtype, shape, data}, C order, little endian).
        dtype: ``"float32"`` or ``"float64"``, the dtype the values are sent in (both encodings).

    Returns:
        Nested lists, or an :class:`EncodedArray` (built without validation: its fields are right by construction).
    """
    target = _DTYPES[dtype]
    values = np.ascontiguousarray(array, dtype=target)
    if encoding == "list":
        return values.tolist()
    return EncodedArray.model_construct(dtype=dtype, shape=list(values.shape),
                                        data=base64.b64encode(values.tobytes()).decode("ascii"))


def check_array(array: np.ndarray, field: str, *, columns: int | None = None, rows: int | None = None, ndim: int = 2,
                min_rows: int = 1, max_rows: int | None = None, max_columns: int | None = None,
                limit_name: str = "HDCONV_MAX_POINTS") -> np.ndarray:
    """Check an array's shape and values at the route (``hdcore.pipelines.checks.array``), as HTTP errors.

    Args:
        array: the parsed request array.
        field: dotted request path used in messages (``"source"``, ``"items.0.K1"``).
        columns: required size of the last axis (ndim 2), or None for any (D >= 1).
        rows: required size of the first axis, or None for any.
        ndim: required number of axes (1 or 2).
        min_rows: fewest rows accepted (e.g. 3 for a rigid transform).
        max_rows: most rows accepted; more is a 413.
        max_columns: most columns accepted (subspace dimension); more is a 413 naming HDCONV_MAX_DIMENSION.
        limit_name: the setting named in the 413 message for ``max_rows``.

    Returns:
        float64 C-contiguous array of the same shape (no copy when it already is one).

    Raises:
        InputError: wrong number of axes, rows or columns, too few rows, NaN or inf (400).
        TooLarge: more rows than ``max_rows`` or columns than ``max_columns`` (413).
    """
    try:
        return checks.array(array, field, ndim=ndim, columns=columns, rows=rows, min_rows=min_rows,
                            min_columns=1 if ndim == 2 else 0, max_rows=max_rows, max_columns=max_columns)
    except checks.CheckError as exc:
        raise check_failure(exc, rows_limit=limit_name) from None
