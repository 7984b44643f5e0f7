from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from hdcore.checkpoints import (
    DERIVED_KEYS,
    CheckpointError,
    CheckpointMeta,
    find_checkpoints,
    load_checkpoint,
    reproduce_command,
    save_checkpoint,
)
from hdcore.inference import NetworkInput, Predictor, grid_offsets
from hdcore.models import build_model

ARCH = {"type": "unet", "dimension": 4, "channels": [4, 8]}


@pytest.fixture
def saved(tmp_path):
    torch.manual_seed(0)
    model = build_model(ARCH)
    return model, save_checkpoint(model, {"task": "essential", "dimension": 4, "metrics": {"f1": 0.5}}, tmp_path, "m")


class TestCheckpoints:
    def test_round_trip_predicts_identically(self, saved):
        model, path = saved
        loaded = load_checkpoint(path)
        meta = json.loads(path.read_text())
        assert loaded.name == "m" and meta["num_parameters"] == sum(p.numel() for p in model.parameters())
        for a, b in zip(model.state_dict().values(), loaded.predictor.model.state_dict().values(), strict=False):
            torch.testing.assert_close(a, b)

    def test_tampered_weights_fail_sha256(self, saved):
        _, path = saved
        weights = path.with_suffix(".safetensors")
        data = bytearray(weights.read_bytes())
        data[-1] ^= 0xFF
        weights.write_bytes(bytes(data))
        with pytest.raises(CheckpointError, match="sha256"):
            load_checkpoint(path)

    def test_missing_weights(self, saved):
        _, path = saved
        path.with_suffix(".safetensors").unlink()
        with pytest.raises(CheckpointError, match="missing"):
            load_checkpoint(path)

    def test_corrupt_metadata(self, saved):
        _, path = saved
        path.write_text("{not json")
        with pytest.raises(CheckpointError, match="unreadable"):
            load_checkpoint(path)

    def test_architecture_mismatch_is_strict(self, saved):
        _, path = saved
        meta = json.loads(path.read_text())
        meta["architecture"]["channels"] = [4, 16]
        path.write_text(json.dumps(meta))
        with pytest.raises(CheckpointError, match="cannot be loaded"):
            load_checkpoint(path)

    def test_bad_task(self, tmp_path):
        with pytest.raises(ValueError, match="task"):
            save_checkpoint(build_model(ARCH), {"task": "segmentation", "dimension": 4}, tmp_path, "x")

    def test_find(self, saved, tmp_path):
        assert find_checkpoints(tmp_path) == [saved[1]]
        assert find_checkpoints(tmp_path / "absent") == []


class TestPredictor:
    def test_batched_equals_alone_and_duplicates_share(self, saved):
        predictor = load_checkpoint(saved[1]).predictor
        rng = np.random.default_rng(0)
        a = np.floor(rng.uniform(0, 10, (200, 4))) + 0.25
        a = np.concatenate([a, a[:20] + 0.5])  # other points of the same voxels
        b = rng.uniform(0, 10, (50, 4))
        items = [NetworkInput(a, np.ones((len(a), 1), np.float32)), NetworkInput(b, np.ones((50, 1), np.float32))]
        together = predictor.predict(items)
        alone = predictor.predict(items[:1])[0]
        np.testing.assert_allclose(together[0], alone, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(together[0][200:], together[0][:20])
        assert together[1].shape == (50,) and ((0 <= together[1]) & (together[1] <= 1)).all()

    def test_empty_item(self, saved):
        predictor = load_checkpoint(saved[1]).predictor
        out = predictor.predict([NetworkInput(np.zeros((0, 4)), np.zeros((0, 1), np.float32)),
                                 NetworkInput(np.ones((3, 4)), np.ones((3, 1), np.float32))])
        assert out[0].shape == (0,) and out[1].shape == (3,)

    def test_wrong_dimension(self, saved):
        predictor = load_checkpoint(saved[1]).predictor
        with pytest.raises(ValueError, match="grid_points"):
            predictor.predict([NetworkInput(np.ones((3, 6)), np.ones((3, 1), np.float32))])

    def test_non_finite(self):
        with pytest.raises(ValueError, match="finite"):
            NetworkInput(np.array([[np.nan, 0, 0, 0]]), np.ones((1, 4), np.float32))


class TestGridShifts:
    def test_offsets_are_fixed_zero_first_and_inside_the_span(self):
        shifts = grid_offsets(5, 8, 16.0)
        assert shifts.shape == (5, 8) and not shifts[0].any()
        assert ((shifts[1:] >= 0) & (shifts[1:] < 16.0)).all() and len({tuple(r) for r in shifts}) == 5
        np.testing.assert_array_equal(shifts, grid_offsets(5, 8, 16.0))
        np.testing.assert_array_equal(shifts[:3], grid_offsets(3, 8, 16.0))  # more grids keep the first ones

    @pytest.mark.parametrize("count,span,match", [(0, 16.0, "grid_shifts"), (2.5, 16.0, "grid_shifts"),
                                                  (2, 0.0, "shift_span")])
    def test_bad_settings_raise(self, count, span, match):
        with pytest.raises(ValueError, match=match):
            grid_offsets(count, 4, span)

    def test_ensemble_is_the_mean_logit_of_the_shifted_single_grids(self, saved):
        single = load_checkpoint(saved[1]).predictor
        ensemble = Predictor(single.model, task="essential", dimension=4, in_channels=1, grid_shifts=3, shift_span=4.0)
        rng = np.random.default_rng(1)
        items = [NetworkInput(rng.uniform(0, 12, (n, 4)), np.ones((n, 1), np.float32)) for n in (300, 40)]
        expected = []
        for item in items:
            logits = [single.point_logits([NetworkInput(item.grid_points + s, item.features)])[0]
                      for s in grid_offsets(3, 4, 4.0)]
            expected.append(1 / (1 + np.exp(-np.mean(logits, axis=0))))
        for got, want in zip(ensemble.predict(items), expected, strict=False):
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        assert not np.allclose(ensemble.predict(items[:1])[0], single.predict(items[:1])[0])

    def test_checkpoint_inference_settings_reach_the_predictor(self, saved):
        _, path = saved
        meta = json.loads(path.read_text())
        meta["inference"] = {"grid_shifts": 3, "shift_span": 8.0}
        path.write_text(json.dumps(meta))
        predictor = load_checkpoint(path).predictor
        assert (predictor.grid_shifts, predictor.shift_span) == (3, 8.0)
        meta["inference"] = {"grid_shifts": 0}
        path.write_text(json.dumps(meta))
        with pytest.raises(CheckpointError, match="inference"):
            load_checkpoint(path)
        meta["inference"] = [4]
        path.write_text(json.dumps(meta))
        with pytest.raises(CheckpointError, match="inference"):
            load_checkpoint(path)


COMMITTED = sorted(Path(__file__).resolve().parents[1].glob("checkpoints/**/*.json"))


class TestCheckpointMeta:
    @pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.stem)
    def test_committed_metadata_round_trips_exactly(self, path):
        raw = json.loads(path.read_text())
        meta = CheckpointMeta.from_dict(raw)
        assert meta.to_dict() == raw
        assert dict(meta) == raw and len(meta) == len(raw) and set(meta) == set(raw)

    def test_reads_like_the_json_object(self, saved):
        _, path = saved
        meta = load_checkpoint(path).meta
        assert isinstance(meta, CheckpointMeta)
        assert meta["task"] == meta.task == "essential" and meta.get("dimension") == 4
        assert meta["metrics"] == {"f1": 0.5} and "metrics" in meta
        assert "calibration" not in meta and meta.get("calibration", "absent") == "absent"
        with pytest.raises(KeyError):
            meta["calibration"]
        assert "extra" not in meta
        assert meta.to_dict() == json.loads(path.read_text())

    def test_is_frozen(self, saved):
        meta = load_checkpoint(saved[1]).meta
        with pytest.raises(dataclasses.FrozenInstanceError):
            meta.task = "line"

    def test_unknown_keys_ride_in_extra(self, saved):
        meta = load_checkpoint(saved[1]).meta
        again = CheckpointMeta.from_dict({**meta, "matcher": "ratio"})
        assert again["matcher"] == "ratio" and again.extra == {"matcher": "ratio"}

    def test_resave_keeps_the_metadata(self, saved, tmp_path):
        model, path = saved
        loaded = load_checkpoint(path)
        keep = {k: v for k, v in loaded.meta.items() if k not in DERIVED_KEYS}
        again = load_checkpoint(save_checkpoint(model, keep, tmp_path, "m"))
        assert again.meta.to_dict() == loaded.meta.to_dict()

    @pytest.mark.parametrize("raw,match", [({"task": "line"}, "lacks"),
                                           ({**dict.fromkeys(("name", "dimension", "architecture", "sha256",
                                                              "weights")), "task": "x"}, "task")])
    def test_bad_metadata_raises(self, raw, match):
        with pytest.raises(ValueError, match=match):
            CheckpointMeta.from_dict(raw)


class TestReproduceCommand:
    def test_quotes_each_argument(self):
        assert reproduce_command(["train", "line", "--out", "a b"]) == "hdconv train line --out 'a b'"
