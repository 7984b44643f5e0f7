"""service.registry: verified loading (clear startup errors), warm-up checks, and model selection per request."""

from __future__ import annotations

import json
import shutil

import pytest

from service.errors import InputError, Unavailable
from service.registry import ModelRegistry, StartupError
from tests.service.conftest import TEST_MODELS


@pytest.fixture
def registry(checkpoint_dir) -> ModelRegistry:
    loaded = ModelRegistry(checkpoint_dir)
    loaded.load()
    return loaded


@pytest.fixture
def copy_dir(checkpoint_dir, tmp_path):
    target = tmp_path / "checkpoints"
    shutil.copytree(checkpoint_dir, target)
    return target


class TestLoad:
    def test_loads_every_checkpoint_with_its_metadata(self, registry):
        assert sorted(registry.models) == sorted(TEST_MODELS)
        for name, (task, dimension, _) in TEST_MODELS.items():
            model = registry.models[name]
            assert (model.task, model.dimension) == (task, dimension)
            described = model.describe()
            assert described["sha256"] == json.loads((registry.checkpoint_dir / f"{name}.json").read_text())["sha256"]
            assert described["num_parameters"] > 0 and described["training"]["steps"] == 0
        assert not registry.ready  # loading alone is not readiness

    @pytest.mark.parametrize("form", ["relative", "absolute"])
    def test_weights_outside_the_checkpoint_folder_are_refused(self, copy_dir, form):
        # A metadata file may only name a file of its own folder; here a valid weights file just outside it.
        outside = copy_dir.parent / "outside.safetensors"
        shutil.copyfile(copy_dir / "registration-test.safetensors", outside)
        meta_path = copy_dir / "registration-test.json"
        meta = json.loads(meta_path.read_text())
        meta["weights"] = "../outside.safetensors" if form == "relative" else str(outside)
        meta_path.write_text(json.dumps(meta))
        with pytest.raises(StartupError, match="not a file name in"):
            ModelRegistry(copy_dir).load()

    def test_tampered_weights_fail_naming_the_file_and_the_sha256(self, copy_dir):
        weights = copy_dir / "line-d4-test.safetensors"
        data = bytearray(weights.read_bytes())
        data[-1] ^= 0xFF
        weights.write_bytes(bytes(data))
        with pytest.raises(StartupError, match=r"line-d4-test.*sha256"):
            ModelRegistry(copy_dir).load()

    def test_missing_weights_fail_naming_the_file(self, copy_dir):
        (copy_dir / "essential-test.safetensors").unlink()
        with pytest.raises(StartupError, match=r"essential-test.*missing"):
            ModelRegistry(copy_dir).load()

    def test_unreadable_metadata_fails_naming_the_file(self, copy_dir):
        (copy_dir / "registration-test.json").write_text("{not json")
        with pytest.raises(StartupError, match="registration-test.json"):
            ModelRegistry(copy_dir).load()

    def test_duplicate_names_fail(self, copy_dir):
        meta = json.loads((copy_dir / "line-d3-test.json").read_text())
        meta["name"] = "line-d4-test"
        (copy_dir / "line-d3-test.json").write_text(json.dumps(meta))
        with pytest.raises(StartupError, match="second checkpoint is named 'line-d4-test'"):
            ModelRegistry(copy_dir).load()

    def test_empty_folder_serves_nothing_and_lists_every_task_missing(self, tmp_path):
        registry = ModelRegistry(tmp_path)
        registry.load()
        assert registry.models == {} and registry.missing_tasks() == ["line", "plane", "registration", "essential"]


class TestWarmUp:
    def test_warm_up_accepts_every_test_model(self, registry):
        registry.warm_up()  # raises StartupError on an invalid output

    def test_warm_up_rejects_a_model_that_gives_no_probability_per_point(self, registry):
        class Broken:
            dimension, in_channels = 3, 1

            def predict(self, items):
                return [item.grid_points[:, 0] * 0 + 2.0 for item in items]  # not in [0, 1]

        model = registry.models["line-d3-test"]
        registry.models["line-d3-test"] = type(model)(model.name, model.task, model.dimension, model.meta, Broken())
        with pytest.raises(StartupError, match="line-d3-test"):
            registry.warm_up()

    @staticmethod
    def _loaded_with_features(copy_dir, features) -> ModelRegistry:
        """The test checkpoints, with ``registration-test`` given these ``input_features``, loaded."""
        meta_path = copy_dir / "registration-test.json"
        meta = json.loads(meta_path.read_text())
        meta["input_features"] = features
        meta_path.write_text(json.dumps(meta))
        registry = ModelRegistry(copy_dir)
        registry.load()
        return registry

    def test_invalid_input_features_stop_the_server_naming_the_model(self, copy_dir):
        registry = self._loaded_with_features(copy_dir, {"length_consistency_voxels": -1})
        with pytest.raises(StartupError, match=r"registration-test.*input_features.*positive"):
            registry.warm_up()

    def test_features_that_do_not_match_in_channels_stop_the_server(self, copy_dir):
        # Valid length-consistency features are 3 per correspondence; the test network takes 1.
        registry = self._loaded_with_features(copy_dir, {"length_consistency_voxels": 1})
        with pytest.raises(StartupError, match=r"registration-test.*give 3 features.*in_channels=1"):
            registry.warm_up()


class TestSelect:
    @pytest.fixture
    def ready(self, registry):
        registry.ready = True
        return registry

    def test_picks_the_task_model(self, ready):
        assert ready.select("registration").name == "registration-test"

    def test_picks_the_model_of_the_input_dimension(self, ready):
        assert ready.select("line", dimension=3).name == "line-d3-test"
        assert ready.select("line", dimension=4).name == "line-d4-test"

    def test_named_model_is_used(self, ready):
        assert ready.select("line", name="line-d4-test", dimension=4).name == "line-d4-test"

    @pytest.mark.parametrize(
        "task, kwargs, field",
        [("line", {"name": "nope"}, "model"), ("line", {"name": "registration-test"}, "model"),
         ("line", {"name": "line-d3-test", "dimension": 4}, "points"), ("line", {"dimension": 5}, "points")],
    )
    def test_unusable_choices_are_input_errors_naming_the_field(self, ready, task, kwargs, field):
        with pytest.raises(InputError) as error:
            ready.select(task, **kwargs)
        assert error.value.field == field

    def test_task_without_checkpoint_is_unavailable(self, ready):
        with pytest.raises(Unavailable, match="no trained checkpoint for task 'plane'"):
            ready.select("plane")

    def test_models_still_warming_are_unavailable(self, registry):
        with pytest.raises(Unavailable, match="warming up"):
            registry.select("registration")
