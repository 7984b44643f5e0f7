"""hdcore.eval.subspace: the harness reproduces known answers for an oracle and a null predictor."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hdcore.data.subspace import SHIFTED_TEST_SEED, generate_sample, shifted_placement
from hdcore.eval.subspace import PAPER_RESULTS, TEST_SEED, evaluate, rewrite_markdown


class _Oracle:
    """Knows the test set: returns the ground-truth labels of the sample whose points it is given."""

    def __init__(self, kind: str, dimension: int, samples: int, seed: int, placement_of=lambda i: "spec") -> None:
        self.dimension = dimension
        self.truth = {}
        for i in range(samples):
            sample = generate_sample(kind, dimension, np.random.default_rng([seed, i]), placement=placement_of(i))
            self.truth[(sample.points.astype(np.float64) * 32).tobytes()] = sample.labels.astype(np.float32)

    def predict(self, items):
        return [self.truth.get(np.asarray(item.grid_points, dtype=np.float64).tobytes(),
                               np.zeros(len(item.grid_points), np.float32)) for item in items]


class _Null:
    def __init__(self, dimension: int) -> None:
        self.dimension = dimension

    def predict(self, items):
        return [np.zeros(len(item.grid_points), np.float32) for item in items]


class TestEvaluate:
    def test_oracle_scores_one_and_null_fails_every_sample(self, tmp_path):
        predictors = {"ours": _Oracle("line", 16, 3, TEST_SEED), "pointnet": _Null(16)}
        result = evaluate("line", [16], predictors, samples=3, out_dir=tmp_path, progress=False)
        ours, null = result.results[16]["ours"].metrics, result.results[16]["pointnet"].metrics
        assert (ours.f1, ours.average_precision, ours.precision, ours.recall) == (1.0, 1.0, 1.0, 1.0)
        assert ours.failed == 0 and ours.mse < 1e-4  # fit to noisy inliers: error well below the noise 1e-4 * (D - k)
        assert (null.f1, null.failed, null.mse) == (0.0, 3, None)
        saved = json.loads(result.json_path.read_text())
        assert saved["results"]["16"]["ours"]["f1"] == 1.0
        assert saved["paper"]["ours"]["16"]["f1"] == PAPER_RESULTS["line"]["ours"][16]["f1"]
        text = result.markdown_path.read_text()
        assert "| Ours (HD ConvNet) | 1.000 / 0.999 |" in text
        assert result.figure_path is not None and result.figure_path.read_bytes()[:4] == b"\x89PNG"

    def test_method_without_a_predictor_at_a_dimension_is_left_out(self, tmp_path):
        result = evaluate("plane", [4, 8], {"ours": {4: _Null(4)}}, samples=1, out_dir=tmp_path, progress=False)
        assert set(result.results[4]) == {"ours"} and result.results[8] == {}
        assert result.figure_path is None

    def test_merge_reevaluates_only_the_given_dimensions(self, tmp_path):
        oracle = _Oracle("plane", 8, 2, TEST_SEED)
        evaluate("plane", [4, 8], {"ours": {4: _Null(4), 8: _Null(8)}}, samples=2, out_dir=tmp_path,
                 command="first", progress=False)
        result = evaluate("plane", [8], {"ours": oracle}, samples=2, out_dir=tmp_path, command="second",
                          progress=False, merge=True)
        assert result.results[4]["ours"].metrics.f1 == 0.0 and result.results[8]["ours"].metrics.f1 == 1.0
        saved = json.loads(result.json_path.read_text())
        assert sorted(saved["results"]) == ["4", "8"]
        assert saved["commands"] == [{"command": "first", "dims": [4], "sets": ["spec"], "methods": ["ours"]},
                                     {"command": "second", "dims": [8], "sets": ["spec"], "methods": ["ours"]}]
        text = result.markdown_path.read_text()
        assert "- `first`: 4D (spec)" in text and "- `second`: 8D (spec)" in text and "## 4D" in text
        with pytest.raises(ValueError, match="seed"):
            evaluate("plane", [8], {"ours": oracle}, samples=1, seed=7, out_dir=tmp_path, progress=False, merge=True)
        # A different sample count merges: each D's results carry their own count, and the header says so.
        result = evaluate("plane", [8], {"ours": oracle}, samples=1, out_dir=tmp_path, progress=False, merge=True)
        assert result.results[8]["ours"].metrics.samples == 1 and result.results[4]["ours"].metrics.samples == 2
        assert "Test set: 2 (1 at 8D) samples per D" in result.markdown_path.read_text()

    def test_a_rerun_of_one_method_supersedes_its_earlier_run_where_other_methods_stay(self, tmp_path):
        both = {"ours": {8: _Null(8)}, "pointnet": {8: _Null(8)}}
        evaluate("plane", [8], both, samples=1, out_dir=tmp_path, command="all", progress=False)
        for command in ("ours once", "ours again"):
            result = evaluate("plane", [8], {"ours": {8: _Null(8)}}, samples=1, out_dir=tmp_path, command=command,
                              progress=False, merge=True)
        saved = json.loads(result.json_path.read_text())
        # "all" still holds the PointNet row; "ours once" holds nothing any more.
        assert [c["command"] for c in saved["commands"]] == ["all", "ours again"]

    def test_placement_shifted_column_and_merge_of_one_set(self, tmp_path):
        # The oracle knows the shifted test set only: it scores 1 there and the spec row keeps the null's 0.
        oracle = _Oracle("line", 8, 2, SHIFTED_TEST_SEED, placement_of=shifted_placement)
        first = evaluate("line", [8], {"ours": _Null(8)}, samples=2, out_dir=tmp_path, command="spec", progress=False)
        assert first.shifted == {}
        result = evaluate("line", [8], {"ours": oracle}, samples=0, shifted_samples=2, out_dir=tmp_path,
                          command="shifted", progress=False, merge=True)
        assert result.results[8]["ours"].metrics.f1 == 0.0 and result.shifted[8]["ours"].metrics.f1 == 1.0
        saved = json.loads(result.json_path.read_text())
        assert saved["shifted"]["seed"] == SHIFTED_TEST_SEED and saved["shifted"]["results"]["8"]["ours"]["f1"] == 1.0
        assert saved["samples"] == 2 and saved["results"]["8"]["ours"]["f1"] == 0.0
        text = result.markdown_path.read_text()
        assert "| Ours (HD ConvNet) | 0.000 / 1.000 / **0.000** (0.999) |" in text
        assert rewrite_markdown(result.json_path).read_text() == text  # the JSON holds all the tables show
        with pytest.raises(ValueError, match="samples"):
            evaluate("line", [8], {"ours": oracle}, samples=0, out_dir=tmp_path, progress=False)

    @pytest.mark.parametrize(
        "kwargs,match",
        [(dict(kind="cube"), "kind"), (dict(dims=[5]), "dims"), (dict(samples=0), "samples"), (dict(predictors={}), "predictors")],
    )
    def test_bad_arguments_raise(self, tmp_path, kwargs, match):
        arguments = dict(kind="line", dims=[4], predictors={"ours": _Null(4)}, samples=1, out_dir=tmp_path) | kwargs
        with pytest.raises(ValueError, match=match):
            evaluate(**arguments)
