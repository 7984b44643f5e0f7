"""hdcore.training.plots: Fig. 4's training curves and the method order."""

from __future__ import annotations

import pytest

from hdcore.training.plots import METHOD_NAMES, ordered_methods, plot_training_curves


class TestPlotTrainingCurves:
    def test_writes_a_png(self, tmp_path):
        logs = {"ours": [{"epoch": e, "precision": 0.1 * e, "recall": 0.1 * e, "f1": 0.1 * e} for e in range(5)]}
        path = plot_training_curves(logs, tmp_path / "fig4" / "curves.png")
        assert path.read_bytes()[:4] == b"\x89PNG"

    def test_missing_key_raises(self, tmp_path):
        with pytest.raises(ValueError, match="recall"):
            plot_training_curves({"ours": [{"epoch": 0, "precision": 0.5, "f1": 0.5}]}, tmp_path / "x.png")


class TestOrderedMethods:
    def test_known_methods_first_in_table_order(self):
        assert ordered_methods({"mine": 0, "yi": 0, "ours": 0}) == ["ours", "yi", "mine"]
        assert list(METHOD_NAMES)[0] == "ours"
