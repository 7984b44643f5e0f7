"""service.arrays: nested lists and base64 arrays in, both encodings out, boundary checks naming the field."""

from __future__ import annotations

import base64

import numpy as np
import pytest

from service.arrays import check_array, encode_array, parse_array
from service.errors import InputError, TooLarge
from tests.service.scenes import decode, encode


class TestParseArray:
    def test_nested_lists_become_float64(self):
        array = parse_array([[1, 2.5, 3], [4, 5, 6]])
        assert array.dtype == np.float64
        np.testing.assert_array_equal(array, [[1, 2.5, 3], [4, 5, 6]])

    @pytest.mark.parametrize("dtype", ["float32", "float64"])
    def test_base64_round_trips_exactly(self, dtype):
        values = np.random.default_rng(0).standard_normal((7, 3)).astype(dtype)
        array = parse_array(encode(values, dtype))
        assert array.dtype == np.dtype(dtype)
        np.testing.assert_array_equal(array, values)

    def test_base64_is_little_endian_c_order(self):
        raw = np.array([[1.0, 2.0], [3.0, 4.0]], dtype="<f8").tobytes(order="C")
        array = parse_array({"dtype": "float64", "shape": [2, 2], "data": base64.b64encode(raw).decode()})
        np.testing.assert_array_equal(array, [[1.0, 2.0], [3.0, 4.0]])

    def test_empty_list_is_an_empty_array(self):
        assert parse_array([]).shape == (0,)

    @pytest.mark.parametrize(
        "value, message",
        [
            ([[1, 2], [3]], "rectangular"),
            ([["a", "b"]], "numbers"),
            ([[1, None]], "numbers"),
            ([[True, False]], "numbers"),
            (3.0, "expected nested lists"),
            ("1,2,3", "expected nested lists"),
            ({"dtype": "int8", "shape": [1], "data": "AA=="}, "invalid encoded array"),
            ({"dtype": "float64", "shape": [2], "data": "not base64!"}, "base64"),
            ({"dtype": "float64", "shape": [3], "data": base64.b64encode(b"\0" * 16).decode()}, "needs 24"),
            ({"dtype": "float64", "shape": [-1], "data": ""}, "invalid encoded array"),
            ({"dtype": "float64", "data": ""}, "invalid encoded array"),
        ],
    )
    def test_malformed_values_raise_value_error(self, value, message):
        with pytest.raises(ValueError, match=message):
            parse_array(value)


class TestEncodeArray:
    def test_list_encoding_is_nested_lists(self):
        assert encode_array(np.arange(4.0).reshape(2, 2), "list") == [[0.0, 1.0], [2.0, 3.0]]

    @pytest.mark.parametrize("dtype", ["float32", "float64"])
    def test_base64_encoding_decodes_to_the_values(self, dtype):
        values = np.random.default_rng(1).standard_normal((4, 4))
        encoded = encode_array(values, "base64", dtype=dtype)
        assert encoded.dtype == dtype and encoded.shape == [4, 4]
        np.testing.assert_array_equal(decode(encoded.model_dump()), values.astype(dtype))

    def test_parse_inverts_encode(self):
        values = np.random.default_rng(2).standard_normal((5, 6))
        np.testing.assert_array_equal(parse_array(encode_array(values, "base64").model_dump()), values)


class TestCheckArray:
    def test_valid_array_passes_unchanged(self):
        values = np.random.default_rng(3).standard_normal((10, 3))
        np.testing.assert_array_equal(check_array(values, "source", columns=3), values)

    @pytest.mark.parametrize(
        "shape, kwargs, message",
        [
            ((10,), {"columns": 3}, r"source must have shape \[N, 3\], got \[10\]"),
            ((10, 2), {"columns": 3}, r"source must have shape \[N, 3\], got \[10, 2\]"),
            ((2, 3), {"columns": 3, "min_rows": 3}, "source must hold at least 3 rows, got 2"),
            ((3, 2), {"columns": 3, "rows": 3}, r"source must have shape \[3, 3\]"),
            ((4, 0), {}, "D >= 1"),
        ],
    )
    def test_bad_shapes_are_input_errors_naming_the_field(self, shape, kwargs, message):
        with pytest.raises(InputError, match=message) as error:
            check_array(np.zeros(shape), "source", **kwargs)
        assert error.value.field == "source"

    @pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
    def test_non_finite_values_are_input_errors_with_their_index(self, bad):
        values = np.zeros((5, 3))
        values[3, 1] = bad
        with pytest.raises(InputError, match=r"items.0.target must be finite, got NaN or inf at index \[3, 1\]"):
            check_array(values, "items.0.target", columns=3)

    def test_too_many_rows_is_too_large(self):
        with pytest.raises(TooLarge, match="HDCONV_MAX_POINTS=10") as error:
            check_array(np.zeros((11, 3)), "points", max_rows=10)
        assert error.value.status_code == 413

    def test_too_many_columns_is_too_large(self):
        with pytest.raises(TooLarge, match="HDCONV_MAX_DIMENSION=8"):
            check_array(np.zeros((11, 9)), "points", max_columns=8)
