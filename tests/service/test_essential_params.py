"""/v1/essential/images request fields (matcher, ratio, max_features, contrast_threshold, descriptor) and the
defaults."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hdcore.geometry.matching import MATCHERS
from hdcore.pipelines.essential import (
    CORRESPONDENCES_MODEL,
    DEFAULT_IMAGE_CONTRAST_THRESHOLD,
    MAX_FEATURES_LIMIT,
    PREFERRED_MODELS,
)
from hdcore.tasks import DEFAULT_MATCHER
from service.schemas.essential import EssentialImagesParams
from tests.service.conftest import start, write_checkpoints
from tests.service.scenes import textured_image
from tests.service.test_essential import ROUTE, body, essential_scene

IMAGES = "/v1/essential/images"
K = [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]


def shifted_pair(seed: int = 0):
    """Image 2 is image 1 moved 12 px right and 5 px down."""
    image = textured_image(seed)
    shifted = np.zeros_like(image)
    shifted[5:, 12:] = image[:-5, :-12]
    return image, shifted


def post_images(client, image1, image2, **params):
    png1, png2 = (cv2.imencode(".png", image)[1].tobytes() for image in (image1, image2))
    return client.post(IMAGES, files={"image1": ("a.png", png1, "image/png"), "image2": ("b.png", png2, "image/png"),
                                      "params": (None, json.dumps({"K1": K, **params}))})


def error_fields(response) -> list[str]:
    return [".".join(str(part) for part in error["loc"][1:]) for error in response.json()["detail"]]


class TestDefaults:
    def test_correspondences_default_to_poselib_prosac_at_its_threshold(self, client):
        scene = essential_scene(seed=3, n=120)
        result = client.post(ROUTE, json=body(scene)).json()
        probability = np.asarray(result["inlier_probability"])
        assert result["estimator"] == "poselib_prosac"
        assert np.any((probability >= 0.05) & (probability < 0.5)), "0.05 and 0.5 must select differently"
        assert result["inliers"] == np.flatnonzero(probability >= 0.05).tolist()

    def test_images_default_to_poselib_prosac(self, client):
        result = post_images(client, *shifted_pair(), max_features=300).json()
        assert result["estimator"] == "poselib_prosac"
        assert result["descriptor"] == "sift"  # a model whose metadata names no descriptor: SIFT


class TestMatchers:
    def test_nearest_neighbours_are_a_superset_of_the_ratio_test_matches(self, client):
        image1, image2 = shifted_pair(1)
        results = {m: post_images(client, image1, image2, max_features=400, matcher=m).json() for m in MATCHERS}
        pairs = {m: {(tuple(a), tuple(b)) for a, b in zip(r["points1"], r["points2"], strict=True)}
                 for m, r in results.items()}
        assert pairs["ratio"] < pairs["nn"], "the ratio test drops some nearest neighbours"
        assert pairs["mutual_nn"] <= pairs["nn"] and pairs["mutual_ratio"] <= pairs["ratio"]
        assert pairs["nn"] < pairs["top2"]
        # Every keypoint of image 1 has one nearest neighbour (nn: one match per keypoint, <= 400), two for top2.
        assert results["top2"]["num_correspondences"] == 2 * results["nn"]["num_correspondences"]
        assert results["nn"]["num_correspondences"] <= 400
        for result in results.values():
            assert result["num_correspondences"] == len(result["inlier_probability"])
        # The true matches follow the shift under every matcher.
        points1, points2 = np.asarray(results["ratio"]["points1"]), np.asarray(results["ratio"]["points2"])
        assert np.mean(np.linalg.norm(points2 - points1 - [12, 5], axis=1) < 1.0) > 0.9

    def test_a_stricter_ratio_keeps_fewer_matches(self, client):
        image1, image2 = shifted_pair(2)
        loose = post_images(client, image1, image2, max_features=400, matcher="ratio", ratio=0.95).json()
        strict = post_images(client, image1, image2, max_features=400, matcher="ratio", ratio=0.5).json()
        assert 0 < strict["num_correspondences"] < loose["num_correspondences"]

    def test_a_lower_contrast_threshold_finds_more_keypoints_on_a_faint_image(self, client):
        image1, image2 = shifted_pair(3)
        faint1, faint2 = (np.uint8(128 + (image.astype(np.float32) - 128) * 0.08) for image in (image1, image2))
        default = post_images(client, faint1, faint2, max_features=2000, matcher="nn").json()
        low = post_images(client, faint1, faint2, max_features=2000, matcher="nn", contrast_threshold=0.005).json()
        assert low["num_correspondences"] > default["num_correspondences"]

    def test_the_default_contrast_threshold_is_below_sifts_own(self, client):
        # DEFAULT_IMAGE_CONTRAST_THRESHOLD (0.01, the measured best) finds more keypoints than OpenCV's 0.04.
        image1, image2 = shifted_pair(3)
        faint1, faint2 = (np.uint8(128 + (image.astype(np.float32) - 128) * 0.3) for image in (image1, image2))
        default = post_images(client, faint1, faint2, max_features=2000, matcher="nn").json()
        standard = post_images(client, faint1, faint2, max_features=2000, matcher="nn", contrast_threshold=0.04).json()
        assert DEFAULT_IMAGE_CONTRAST_THRESHOLD < 0.04
        assert default["num_correspondences"] > standard["num_correspondences"] > 0

    def test_images_without_enough_matches_get_200_and_a_reason(self, client):
        blank = np.full((64, 64), 128, np.uint8)
        response = post_images(client, blank, blank)
        assert response.status_code == 200, response.text
        result = response.json()
        assert result["essential"] is None and result["rotation"] is None and result["translation"] is None
        assert result["num_correspondences"] == 0 and "needs >= 5" in result["reason"]


@pytest.mark.parametrize("params, field", [
    ({"max_features": 7}, "params.max_features"),
    ({"max_features": MAX_FEATURES_LIMIT + 1}, "params.max_features"),
    ({"max_features": 100.5}, "params.max_features"),
    ({"matcher": "lmeds"}, "params.matcher"),
    ({"ratio": 0.0}, "params.ratio"),
    ({"ratio": 1.01}, "params.ratio"),
    ({"ratio": "x"}, "params.ratio"),
    ({"contrast_threshold": 0.0}, "params.contrast_threshold"),
    ({"descriptor": "surf"}, "params.descriptor"),
    ({"descriptor": 1}, "params.descriptor"),
], ids=["features-7", "features-over-limit", "features-float", "matcher", "ratio-0", "ratio-above-1", "ratio-str",
        "contrast-0", "descriptor-unknown", "descriptor-int"])
def test_bad_image_params_get_422_naming_the_field(client, params, field):
    response = post_images(client, *shifted_pair(), **params)
    assert response.status_code == 422, response.text
    assert field in error_fields(response), response.text


def test_the_openapi_description_lists_the_fields(client):
    schema = client.get("/openapi.json").json()
    text = json.dumps(schema)
    for name in ("max_features", "matcher", "ratio", "contrast_threshold", "poselib_prosac", "mutual_nn", "top2",
                 "descriptor", "rootsift"):
        assert name in text
    assert f"<= {MAX_FEATURES_LIMIT}" in text


@pytest.fixture(scope="module")
def ratio_server(tmp_path_factory):
    """A server whose only essential model takes the SIFT ratio as a fifth input channel."""

    directory = write_checkpoints(tmp_path_factory.mktemp("ratio-checkpoints"),
                                  {"essential-ratio-test": ("essential", 4, 5)})
    meta_path = directory / "essential-ratio-test.json"
    meta = json.loads(meta_path.read_text())
    meta["estimator_thresholds"] = {"poselib_prosac": 0.999}  # a per-model default (far from 0.05)
    meta["estimator_search_inliers"] = {"poselib_prosac": 16}  # small enough for a subset search on 400 rows
    meta["estimator_refine_probability"] = {"poselib_prosac": 0.5}  # a final refinement on the p >= 0.5 consensus
    meta["descriptor"] = "rootsift"  # trained on RootSIFT matches: /images computes those for it
    meta_path.write_text(json.dumps(meta))
    running = start(tmp_path_factory.mktemp("ratio-logs"), directory)
    yield running
    running.stop()


class TestRatioFeatureModels:
    def test_correspondences_need_the_ratios_and_use_them(self, ratio_server):
        scene = essential_scene(seed=5, n=80)
        with ratio_server.client() as http:
            missing = http.post(ROUTE, json=body(scene))
            assert missing.status_code == 400 and missing.json()["field"] == "ratios", missing.text
            short = http.post(ROUTE, json=body(scene, ratios=[0.5] * 79))
            assert short.status_code == 400 and short.json()["field"] == "ratios", short.text
            low = http.post(ROUTE, json=body(scene, ratios=[0.1] * 80)).json()
            high = http.post(ROUTE, json=body(scene, ratios=[0.9] * 80)).json()
        # The fifth channel reaches the network: other ratios, other probabilities (an untrained net).
        assert not np.allclose(low["inlier_probability"], high["inlier_probability"])

    def test_images_compute_the_ratios_themselves(self, ratio_server):
        with ratio_server.client() as http:
            response = post_images(http, *shifted_pair(4), max_features=300, matcher="nn")
        assert response.status_code == 200, response.text
        assert response.json()["num_correspondences"] == len(response.json()["inlier_probability"]) > 0

    def test_images_match_the_models_descriptor_unless_the_request_names_one(self, ratio_server):
        with ratio_server.client() as http:
            listed = {m["name"]: m for m in http.get("/v1/models").json()["models"]}["essential-ratio-test"]
            default = post_images(http, *shifted_pair(4), max_features=300, matcher="nn").json()
            sift = post_images(http, *shifted_pair(4), max_features=300, matcher="nn", descriptor="sift").json()
        assert listed["descriptor"] == "rootsift"
        assert default["descriptor"] == "rootsift" and sift["descriptor"] == "sift"
        # The same keypoints, one nearest neighbour each; RootSIFT's ratios are not SIFT's, and the fifth channel
        # carries them into the network.
        assert default["num_correspondences"] == sift["num_correspondences"] > 0
        assert not np.allclose(default["inlier_probability"], sift["inlier_probability"])

    def test_the_models_own_threshold_applies_unless_the_request_gives_one(self, ratio_server):
        scene = essential_scene(seed=6, n=120)
        with ratio_server.client() as http:
            default = http.post(ROUTE, json=body(scene, ratios=[0.5] * 120)).json()
            explicit = http.post(ROUTE, json=body(scene, ratios=[0.5] * 120, threshold=0.0)).json()
        probability = np.asarray(default["inlier_probability"])
        assert np.any(probability < 0.999), "the two thresholds must select differently"
        assert default["inliers"] == np.flatnonzero(probability >= 0.999).tolist()
        assert explicit["inliers"] == list(range(120))


ORIENTATION_MODEL = "essential-mnn-sc-hybrid-rootsift-orientation"


@pytest.fixture(scope="module")
def named_server(tmp_path_factory):
    """A server with the bundled essential models' names (small untrained nets): the defaults pick by name."""
    models = {"essential": ("essential", 4, 4), "essential-sc": ("essential", 4, 4),
              "essential-sc-wide": ("essential", 4, 4),
              "essential-nn-sc": ("essential", 4, 5), "essential-mnn-sc": ("essential", 4, 5),
              "essential-mnn-sc-hybrid": ("essential", 4, 5), "essential-mnn-sc-hybrid-rootsift": ("essential", 4, 5),
              "essential-mnn-sc-hybrid-rootsift-orientation": ("essential", 4, 8)}
    running = start(tmp_path_factory.mktemp("named-logs"),
                    write_checkpoints(tmp_path_factory.mktemp("named-checkpoints"), models))
    yield running
    running.stop()


class TestDefaultModels:
    def test_images_default_to_mutual_nearest_neighbours_and_the_net_trained_on_them(self, named_server):
        with named_server.client() as client:
            result = post_images(client, *shifted_pair(2), max_features=300)
            assert result.status_code == 200, result.text
            assert result.json()["model"] == PREFERRED_MODELS[DEFAULT_MATCHER] == "essential-mnn-sc-hybrid-rootsift"
            for matcher in ("ratio", "nn", "mutual_nn"):
                chosen = post_images(client, *shifted_pair(2), max_features=300, matcher=matcher).json()["model"]
                assert chosen == PREFERRED_MODELS[matcher], matcher

    def test_correspondences_without_a_model_get_the_net_that_needs_no_ratios(self, named_server):
        scene = essential_scene(seed=4, n=60)
        with named_server.client() as client:
            result = client.post(ROUTE, json=body(scene))
            assert result.status_code == 200, result.text
            assert result.json()["model"] == CORRESPONDENCES_MODEL == "essential-sc-wide"
            named = client.post(ROUTE, json={**body(scene), "model": "essential"}).json()
            assert named["model"] == "essential"  # a named model still wins

    def test_images_feed_a_net_the_keypoint_orientation_and_scale_changes_it_takes(self, named_server):
        # an 8-channel net (coords, ratio, cos / sin of the orientation change, log scale change): the route
        # computes its features from SIFT's own keypoints
        with named_server.client() as client:
            result = post_images(client, *shifted_pair(3), max_features=300, model=ORIENTATION_MODEL)
        assert result.status_code == 200, result.text
        assert result.json()["model"] == ORIENTATION_MODEL
        assert len(result.json()["inlier_probability"]) == result.json()["num_correspondences"] > 20

    def test_correspondences_refuse_a_net_that_needs_keypoint_orientations_naming_the_model(self, named_server):
        scene = essential_scene(seed=5, n=60)
        with named_server.client() as client:
            response = client.post(ROUTE, json={**body(scene, ratios=[0.5] * 60), "model": ORIENTATION_MODEL})
            batch = client.post("/v1/essential/correspondences/batch", json={"items": [
                body(scene), {**body(scene, ratios=[0.5] * 60), "model": ORIENTATION_MODEL}]})
            alive = client.get("/healthz")
        assert response.status_code == 400, response.text
        assert response.json()["field"] == "model"
        assert "orientation" in response.json()["detail"]
        assert batch.status_code == 400 and batch.json()["field"] == "items.1.model", batch.text
        assert alive.status_code == 200


def test_the_models_search_size_is_listed_and_served(ratio_server):
    # 400 rows at threshold 0: an untrained net's p sums to ~200 expected inliers, so E = 16 runs two subset
    # searches (2 x ceil(400 * 16 / 200) <= 400) and the answer is a pose fitted on every row.
    scene = essential_scene(seed=7, n=400)
    with ratio_server.client() as http:
        listed = {m["name"]: m for m in http.get("/v1/models").json()["models"]}["essential-ratio-test"]
        response = http.post(ROUTE, json=body(scene, ratios=[0.5] * 400, threshold=0.0))
    assert listed["estimator_search_inliers"] == {"poselib_prosac": 16}
    assert listed["estimator_refine_probability"] == {"poselib_prosac": 0.5}
    assert listed["estimator_thresholds"] == {"poselib_prosac": 0.999}
    assert response.status_code == 200, response.text
    assert response.json()["essential"] is not None and len(response.json()["inliers"]) == 400


def test_a_models_estimator_settings_apply_to_its_own_estimator_only():
    # What the routes pass to estimate_matches: the model's measured settings for the requested estimator.
    meta = {"estimator_search_inliers": {"poselib_prosac": 128}, "estimator_refine_probability": {"poselib_prosac": 0.3}}
    prosac = EssentialImagesParams(K1=np.eye(3).tolist())
    assert prosac.estimator_options_for(meta) == {"search_inliers": 128, "refine_probability": 0.3}
    magsac = EssentialImagesParams(K1=np.eye(3).tolist(), estimator="magsac")
    assert magsac.estimator_options_for(meta) == {"search_inliers": None, "refine_probability": None}
    assert prosac.estimator_options_for({}) == {"search_inliers": None, "refine_probability": None}
