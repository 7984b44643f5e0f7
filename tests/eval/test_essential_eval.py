"""hdcore.eval.essential: regimes of nearest-neighbour pairs, gt_suspect split, AUC beside mAP in the rows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hdcore.checkpoints import save_checkpoint
from hdcore.eval.essential import evaluate, load_predictors, network_input, regime_view, split_suspect
from hdcore.models import build_model
from hdcore.training.essential import default_architecture
from tests.data.test_essential_data import hand_made_pair
from tests.geometry.test_epipolar import two_view_scene


def scene_pair(name: str, seed: int, gt_suspect: bool = False):
    """A pair with exact inliers (ratio 0.5) and random outliers (ratio 0.95), half of them mutual."""
    scene = two_view_scene(seed=seed, n=120, outlier_ratio=0.5, noise_px=0.0)
    base = hand_made_pair(name, 120, seed)
    ratios = np.where(scene.inlier, 0.5, 0.95).astype(np.float32)
    return dataclasses.replace(base, x1=scene.x1, x2=scene.x2, labels=scene.inlier, R=scene.R, t=scene.t,
                               ratios=ratios, mutual=np.arange(120) % 2 == 0,
                               distances=np.ones(120, np.float32), gt_suspect=gt_suspect)


def test_regime_views_select_the_documented_matches():
    pair = scene_pair("a", 1)
    ratio, mutual, nn = (regime_view(pair, r) for r in ("ratio", "mutual_nn", "nn"))
    assert nn is pair
    np.testing.assert_array_equal(ratio.x1, pair.x1[pair.ratios < 0.8])
    assert ratio.labels.all() and len(ratio) == pair.labels.sum()  # only the inliers pass the ratio test here
    np.testing.assert_array_equal(mutual.x2, pair.x2[::2])
    with pytest.raises(ValueError, match="regime"):
        regime_view(pair, "top2")


def test_split_suspect_keeps_the_flagged_pairs_apart():
    pairs = [scene_pair("a", 1), scene_pair("b", 2, gt_suspect=True), scene_pair("c", 3)]
    split = split_suspect(pairs, "real")
    assert [p.name for p in split["real"]] == ["a", "c"] and [p.name for p in split["real, gt_suspect"]] == ["b"]
    assert list(split_suspect(pairs[:1], "real")) == ["real"]


class FivePredictor:
    in_channels = 5

    def predict(self, items):
        return [1.0 - item.features[:, 4] for item in items]  # a low ratio: a probable inlier


def test_rows_report_auc_and_map_and_a_ratio_network_sees_the_ratios(tmp_path):
    pairs = [scene_pair(f"p{i}", 10 + i) for i in range(3)]
    assert network_input(FivePredictor(), pairs[0]).features.shape == (120, 5)
    results = evaluate({"synthetic": pairs}, {"ratio net": FivePredictor()}, tmp_path)
    rows = {row["method"]: row for row in results["datasets"]["synthetic"]["rows"]}
    ratio_poselib = rows["SIFT + ratio + PoseLib"]
    # exact matches: every pose is (numerically) right, so AUC and mAP are ~1 at every threshold
    assert ratio_poselib["auc"]["10"] > 0.95 and ratio_poselib["map"]["10"] == 1.0
    network = rows["SIFT NN + ratio net + PoseLib PROSAC by p, p >= 0.05"]
    assert network["precision"] == pytest.approx(1.0) and network["recall"] == pytest.approx(1.0)
    # the estimate's verified inliers: the exact matches on their epipolar lines (random outliers land in the
    # labels' band around a line ~1 % of the time), so F1 near 1 for the network and the classical rows
    assert network["verified_f1"] > 0.95 and ratio_poselib["verified_f1"] > 0.95
    text = (tmp_path / "essential.md").read_text()
    assert "AUC@10°" in text and "verified F1" in text


def test_a_rootsift_network_runs_on_the_rootsift_matches_of_the_same_pairs(tmp_path):
    pairs = [scene_pair(f"p{i}", 20 + i) for i in range(2)]
    # The "RootSIFT" matches of the same pairs carry other ratios: the outliers' are low here, so a network that
    # ran on them would call the outliers inliers (precision 0) where on the SIFT ratios it is exact.
    flipped = [dataclasses.replace(p, ratios=np.where(p.labels, 0.95, 0.5).astype(np.float32)) for p in pairs]
    results = evaluate({"synthetic": pairs}, {"sift net": FivePredictor(), "root net": FivePredictor()}, tmp_path,
                       descriptors={"root net": "rootsift"}, alternates={"rootsift": {"synthetic": flipped}})
    rows = {row["method"]: row for row in results["datasets"]["synthetic"]["rows"]}
    assert rows["SIFT NN + sift net + PoseLib"]["precision"] == pytest.approx(1.0)
    assert rows["RootSIFT NN + root net + PoseLib"]["precision"] == pytest.approx(0.0)
    assert {"RootSIFT ratio + PoseLib", "RootSIFT mutual NN + PoseLib"} <= set(rows)
    with pytest.raises(ValueError, match="alternates"):
        evaluate({"synthetic": pairs}, {"root net": FivePredictor()}, tmp_path, descriptors={"root net": "rootsift"})
    with pytest.raises(ValueError, match="must hold"):
        evaluate({"synthetic": pairs}, {}, tmp_path, alternates={"rootsift": {"synthetic": flipped[:1]}})


def test_a_checkpoints_descriptor_reaches_its_label(tmp_path):
    architecture = {**default_architecture("ours-sc"), "channels": [8, 8]}
    meta = {"task": "essential", "dimension": 4, "method": "ours-sc", "matcher": "mutual_nn"}
    paths = [save_checkpoint(build_model(architecture), {**meta, "descriptor": "rootsift"}, tmp_path, "root"),
             save_checkpoint(build_model(architecture), {**meta, "descriptor": "surf"}, tmp_path, "bad")]
    _, _, _, descriptors = load_predictors(paths[:1])
    assert descriptors == {"Ours+SC (mutual NN) (RootSIFT)": "rootsift"}
    with pytest.raises(ValueError, match="descriptor"):
        load_predictors(paths[1:])


@pytest.mark.parametrize(("matcher", "regime", "label"), [("ratio", "ratio", "Ours+SC"), ("nn", "nn", "Ours+SC (NN)"),
                                                          ("top2", "nn", "Ours+SC (NN)"),
                                                          ("mutual_nn", "mutual_nn", "Ours+SC (mutual NN)")])
def test_a_network_gets_the_regime_it_was_trained_on(tmp_path, matcher, regime, label):
    architecture = {**default_architecture("ours-sc"), "channels": [8, 8]}
    meta = {"task": "essential", "dimension": 4, "method": "ours-sc", "matcher": matcher}
    path = save_checkpoint(build_model(architecture), meta, tmp_path, "net")
    predictors, regimes, settings, descriptors = load_predictors([path])
    assert list(predictors) == [label] and regimes == {label: regime}
    assert settings == {label: {"search_inliers": None, "refine_probability": None}}
    assert descriptors == {label: "sift"}


def test_two_checkpoints_of_one_method_and_regime_get_distinct_labels_naming_the_second(tmp_path):
    architecture = {**default_architecture("ours-sc"), "channels": [8, 8]}
    meta = {"task": "essential", "dimension": 4, "method": "ours-sc", "matcher": "ratio"}
    searched = {**meta, "estimator_search_inliers": {"poselib_prosac": 256},
                "estimator_refine_probability": {"poselib_prosac": 0.3, "magsac": 0.9}}
    paths = [save_checkpoint(build_model(architecture), m, tmp_path, name)
             for m, name in ((searched, "first"), (meta, "second"))]
    predictors, _, settings, _ = load_predictors(paths)
    assert list(predictors) == ["Ours+SC", "Ours+SC [second]"]
    assert settings == {"Ours+SC": {"search_inliers": 256, "refine_probability": 0.3},
                        "Ours+SC [second]": {"search_inliers": None, "refine_probability": None}}
