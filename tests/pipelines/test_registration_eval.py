"""hdcore.eval.registration: the Table-3 rows, their metrics and files, and the real reg3d loader."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.metrics import precision_score, recall_score

from hdcore.data.registration import generate_split
from hdcore.data.scans import ScanConfig
from hdcore.eval.registration import DEFAULT_REAL_ROOT, evaluate, load_real_pairs
from hdcore.eval.registration_results import METHODS

ROWS = ["fpfh_fgr", "fpfh_ransac_100k", "fpfh_ours_ransac", "fpfh_ours_procrustes", "fpfh_yi_ransac"]


class LabelNoise:
    """A stand-in network from the ground truth: every outlier below 0.5, inliers spread over [0.3, 1)."""

    def __init__(self, pairs):
        self.labels = {len(p.labels): p.labels for p in pairs}

    def predict(self, items):
        outputs = []
        for item in items:
            labels = self.labels[len(item.grid_points)]
            rng = np.random.default_rng(len(labels))
            noisy = np.where(labels, rng.uniform(0.3, 1.0, len(labels)), rng.uniform(0.0, 0.5, len(labels)))
            outputs.append(noisy.astype(np.float32))
        return outputs


@pytest.fixture(scope="module")
def pairs():
    found = generate_split("test", 3, start=52, config=ScanConfig(object_fraction=1.0))
    assert len({len(p.labels) for p in found}) == 3  # LabelNoise tells pairs apart by their size
    return found


@pytest.fixture(scope="module")
def evaluation(pairs, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    return evaluate(
        pairs, LabelNoise(pairs), None, methods=ROWS, out_dir=out, pair_limits={"fpfh_fgr": 2}, progress=False
    )


class TestEvaluate:
    def test_writes_markdown_json_and_figure(self, evaluation):
        assert evaluation.markdown_path.exists() and evaluation.json_path.exists()
        assert evaluation.figure_path is not None and evaluation.figure_path.stat().st_size > 10_000
        text = evaluation.markdown_path.read_text()
        for key in ROWS:
            assert METHODS[key].label in text
        assert "not run: no yi predictor" in text

    def test_rows_without_a_predictor_are_skipped_not_run(self, evaluation):
        assert set(evaluation.skipped) == {"fpfh_yi_ransac"}
        assert "fpfh_yi_ransac" not in evaluation.summaries["synthetic"]

    def test_pair_limits_cut_a_row_to_its_first_pairs(self, evaluation, pairs):
        results = evaluation.results["synthetic"]
        assert [r.pair for r in results if r.method == "fpfh_fgr"] == [p.name for p in pairs[:2]]
        assert evaluation.summaries["synthetic"]["fpfh_fgr"].pairs == 2

    def test_success_rate_and_errors_agree_with_the_per_pair_results(self, evaluation):
        data = json.loads(evaluation.json_path.read_text())["datasets"]["synthetic"]
        for key, summary in data["methods"].items():
            rows = [r for r in data["per_pair"] if r["method"] == key]
            assert summary["success_rate"] == pytest.approx(np.mean([r["success"] for r in rows]))
            good = [r["rre_deg"] for r in rows if r["success"]]
            assert summary["rre_mean_success"] == (pytest.approx(np.mean(good)) if good else None)

    def test_network_metrics_match_scikit_learn(self, evaluation, pairs):
        network = LabelNoise(pairs)
        results = {r.pair: r for r in evaluation.results["synthetic"] if r.method == "fpfh_ours_ransac"}
        for pair in pairs:
            predicted = network.predict([type("Item", (), {"grid_points": pair.source})()])[0] >= 0.5
            assert results[pair.name].precision == pytest.approx(precision_score(pair.labels, predicted))
            assert results[pair.name].recall == pytest.approx(recall_score(pair.labels, predicted))

    def test_filtering_raises_the_inlier_ratio_the_estimator_sees(self, evaluation, pairs):
        for pair in pairs:
            rows = {r.method: r for r in evaluation.results["synthetic"] if r.pair == pair.name}
            assert rows["fpfh_ransac_100k"].input_inlier_ratio == pytest.approx(pair.inlier_ratio)
            assert rows["fpfh_ours_ransac"].input_inlier_ratio > 2 * pair.inlier_ratio

    def test_ransac_rows_report_the_validations_open3d_ran(self, evaluation):
        for r in evaluation.results["synthetic"]:
            if r.estimator == "ransac":
                assert r.ransac_validations is not None and r.ransac_validations >= 1
                assert 1 <= r.ransac_hypotheses <= METHODS[r.method].ransac_iterations
            else:
                assert r.ransac_validations is None

    def test_a_good_filter_with_procrustes_registers_the_pairs(self, evaluation):
        assert evaluation.summaries["synthetic"]["fpfh_ours_procrustes"].success_rate >= 2 / 3

    @pytest.mark.parametrize(
        ("kwargs", "name"),
        [
            ({"methods": ["fpfh_teaser"]}, "methods"),
            ({"threshold": 1.5}, "threshold"),
            ({"pair_limits": {"fpfh_fgr": 0}}, "pair_limits"),
        ],
    )
    def test_bad_arguments_raise_naming_them(self, pairs, tmp_path, kwargs, name):
        with pytest.raises(ValueError, match=name):
            evaluate(pairs, None, None, out_dir=tmp_path, progress=False, **kwargs)

    def test_no_pairs_raise(self, tmp_path):
        with pytest.raises(ValueError, match="pairs"):
            evaluate([], out_dir=tmp_path)


@pytest.mark.skipif(
    not (DEFAULT_REAL_ROOT / "manifest.json").exists(), reason="../shared/data/real is not here"
)
class TestLoadRealPairs:
    def test_each_reg3d_pair_keeps_its_voxel_and_thresholds(self):
        pairs = {p.name: p for p in load_real_pairs()}
        assert set(pairs) == {"pcl_bun0_bun4", "small_gicp_lidar", "small_gicp_lidar_yaw"}
        for name, pair in pairs.items():
            meta = json.loads((DEFAULT_REAL_ROOT / "reg3d" / name / "meta.json").read_text())
            assert (pair.voxel_size, pair.rte_max, pair.rre_max) == (
                meta["voxel_size"],
                meta["rte_max"],
                15.0,
            )
            T = np.loadtxt(DEFAULT_REAL_ROOT / "reg3d" / name / "T_target_source.txt")
            residual = np.linalg.norm(pair.source @ T[:3, :3].T + T[:3, 3] - pair.target, axis=1)
            np.testing.assert_array_equal(pair.labels, residual < 2 * pair.voxel_size)
