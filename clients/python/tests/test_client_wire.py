"""Tests of hdconv_client._wire: arrays on the wire (base64 of little-endian C-order bytes, or lists)."""

from __future__ import annotations

import base64
import struct

import numpy as np
import pytest

from hdconv_client import _wire


class TestEncodeArray:
    def test_base64_bytes_are_little_endian_c_order(self):
        array = np.array([[1.5, -2.0], [3.25, 4.0]], dtype=np.float32)
        encoded = _wire.encode_array(array, "base64")
        # Independent reference: struct's explicit little-endian packing, row by row.
        expected = base64.b64encode(struct.pack("<4f", 1.5, -2.0, 3.25, 4.0)).decode()
        assert encoded == {"dtype": "float32", "shape": [2, 2], "data": expected}

    def test_big_endian_input_is_swapped_to_little_endian(self):
        array = np.array([1.0, 2.0], dtype=">f8")
        encoded = _wire.encode_array(array.astype(np.float64), "base64")
        assert base64.b64decode(encoded["data"]) == struct.pack("<2d", 1.0, 2.0)

    def test_float64_round_trip_is_exact(self):
        array = np.random.default_rng(0).normal(size=(17, 3)) * 1e6
        decoded = _wire.decode_array(_wire.encode_array(array, "base64"), "x", np.float64)
        np.testing.assert_array_equal(decoded, array)

    def test_list_encoding_is_nested_lists(self):
        assert _wire.encode_array(np.array([[1.0, 2.0]]), "list") == [[1.0, 2.0]]


class TestDecodeArray:
    def test_decodes_hand_built_base64(self):
        value = {
            "dtype": "float64",
            "shape": [3],
            "data": base64.b64encode(struct.pack("<3d", 1, 2, 3)).decode(),
        }
        np.testing.assert_array_equal(_wire.decode_array(value, "x"), [1.0, 2.0, 3.0])

    def test_result_is_writable(self):
        value = {"dtype": "float32", "shape": [1], "data": base64.b64encode(struct.pack("<f", 1)).decode()}
        array = _wire.decode_array(value, "x", np.float32)
        array[0] = 5.0
        assert array[0] == 5.0

    def test_nested_lists(self):
        np.testing.assert_array_equal(_wire.decode_array([[1, 2], [3, 4]], "x", np.int64), [[1, 2], [3, 4]])

    @pytest.mark.parametrize(
        ("value", "match"),
        [
            ({"dtype": "float16", "shape": [1], "data": "AAA="}, "unsupported encoded dtype 'float16'"),
            (
                {"dtype": "float32", "shape": [2], "data": base64.b64encode(b"\0" * 4).decode()},
                "needs 8 bytes",
            ),
            ({"dtype": "float32", "shape": [1], "data": "not base64!"}, "invalid encoded array"),
            ({"dtype": "float32", "data": "AAAAAA=="}, "shape"),
        ],
    )
    def test_inconsistent_encoding_raises_naming_field(self, value, match):
        with pytest.raises(ValueError, match=f"transform: .*{match}"):
            _wire.decode_array(value, "transform")
