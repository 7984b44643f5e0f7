"""/v1/essential/*: known relative poses recovered (E, R, t), both encodings, batches, and the image route."""

from __future__ import annotations

import io
import json

import cv2
import numpy as np
import pytest
from PIL import Image

from hdcore.data.essential import SPLITS, generate_pairs
from hdcore.data.image_pairs import render_pair
from hdcore.pipelines.essential import CORRESPONDENCES_MODEL, DEFAULT_MATCHER, PREFERRED_MODELS
from tests.service.conftest import require_task
from tests.service.scenes import (
    decode,
    encode,
    essential_error,
    essential_scene,
    rotation_error_deg,
    textured_image,
)

ROUTE = "/v1/essential/correspondences"


def body(scene, **options) -> dict:
    return {"points1": scene.points1.tolist(), "points2": scene.points2.tolist(), "K1": scene.K.tolist(), **options}


def translation_angle_deg(t, t_gt) -> float:
    """DESIGN.md: the angle between t and t_gt, sign-agnostic."""
    cosine = abs(float(np.dot(t, t_gt))) / (np.linalg.norm(t) * np.linalg.norm(t_gt))
    return float(np.degrees(np.arccos(min(1.0, cosine))))


def assert_pose(result: dict, scene, max_deg: float = 1.0) -> None:
    E, R, t = (np.asarray(result[key]) for key in ("essential", "rotation", "translation"))
    assert rotation_error_deg(R, scene.R) < max_deg
    assert translation_angle_deg(t, scene.t) < max_deg
    np.testing.assert_allclose(np.linalg.norm(t), 1.0, atol=1e-6)
    assert essential_error(E, scene.E) < 0.02


class TestCorrespondences:
    @pytest.mark.parametrize("estimator", ["magsac", "ransac"])
    def test_robust_estimators_recover_a_known_pose_at_20_percent_outliers(self, client, estimator):
        # threshold 0: every match goes to the estimator, whatever the untrained test network says.
        scene = essential_scene(seed=1, n=300, outlier_ratio=0.2, noise_px=0.3)
        response = client.post(ROUTE, json=body(scene, estimator=estimator, threshold=0.0))
        assert response.status_code == 200, response.text
        assert_pose(response.json(), scene)

    def test_weighted_eight_point_on_exact_matches_is_exact(self, client):
        scene = essential_scene(seed=2, n=100, outlier_ratio=0.0)
        result = client.post(ROUTE, json=body(scene, estimator="weighted8pt", threshold=0.0)).json()
        assert_pose(result, scene, max_deg=1e-3)

    def test_response_follows_the_contract(self, client):
        scene = essential_scene(seed=3, n=120)
        result = client.post(ROUTE, json=body(scene, K2=scene.K.tolist())).json()
        probability = np.asarray(result["inlier_probability"])
        assert probability.shape == (120,) and np.all((probability >= 0) & (probability <= 1))
        # The default estimator is poselib_prosac (DESIGN.md), at its default threshold 0.05.
        assert result["estimator"] == "poselib_prosac"
        assert result["inliers"] == np.flatnonzero(probability >= 0.05).tolist()
        assert result["num_inliers"] == len(result["inliers"]) and result["model"] == "essential-test"
        assert {"parse", "prepare", "queue", "network", "estimate", "total"} <= set(result["timing_ms"])

    def test_verified_inliers_are_the_predicted_inliers_on_their_epipolar_lines(self, client):
        # threshold 0: every match is a predicted inlier; 30 % outliers at random pixels, exact true matches.
        scene = essential_scene(seed=4, n=300, outlier_ratio=0.3)
        result = client.post(ROUTE, json=body(scene, threshold=0.0)).json()
        verified = np.asarray(result["verified_inliers"], dtype=int)
        assert set(verified) <= set(result["inliers"]) and set(result["model_inliers"]) <= set(verified)
        # the true matches all pass, and an outlier only where it fell near its epipolar line (~1 %)
        assert scene.inlier[verified].mean() > 0.95 and scene.inlier.sum() == np.isin(np.flatnonzero(scene.inlier), verified).sum()

    @pytest.mark.parametrize("estimator, expected", [("magsac", 0.5), ("poselib_prosac", 0.05)])
    def test_a_missing_threshold_is_the_estimators_default(self, client, estimator, expected):
        scene = essential_scene(seed=3, n=120)
        result = client.post(ROUTE, json=body(scene, estimator=estimator)).json()
        probability = np.asarray(result["inlier_probability"])
        assert np.any((probability >= 0.05) & (probability < 0.5)), "the two defaults must select differently"
        assert result["inliers"] == np.flatnonzero(probability >= expected).tolist()
        explicit = client.post(ROUTE, json=body(scene, estimator=estimator, threshold=0.3)).json()
        assert explicit["inliers"] == np.flatnonzero(probability >= 0.3).tolist()

    def test_base64_arrays_give_the_list_result(self, client):
        scene = essential_scene(seed=4, n=200, outlier_ratio=0.0)
        listed = client.post(ROUTE, json=body(scene, estimator="weighted8pt", threshold=0.0)).json()
        encoded = client.post(ROUTE, json={"points1": encode(scene.points1), "points2": encode(scene.points2),
                                           "K1": encode(scene.K), "estimator": "weighted8pt", "threshold": 0.0,
                                           "array_encoding": "base64"}).json()
        np.testing.assert_array_equal(decode(encoded["inlier_probability"]), np.float32(listed["inlier_probability"]))
        for key in ("essential", "rotation", "translation"):
            np.testing.assert_allclose(decode(encoded[key]), listed[key], atol=1e-12)

    def test_distortion_is_removed_before_estimation(self, client):
        scene = essential_scene(seed=5, n=150, outlier_ratio=0.0)
        dist = np.array([-0.2, 0.05, 0.001, -0.001, 0.0])
        distorted = [cv2.projectPoints(
            np.column_stack([(p - scene.K[:2, 2]) / scene.K[0, 0], np.ones(len(p))]), np.zeros(3), np.zeros(3),
            scene.K, dist)[0].reshape(-1, 2) for p in (scene.points1, scene.points2)]
        result = client.post(ROUTE, json={"points1": distorted[0].tolist(), "points2": distorted[1].tolist(),
                                          "K1": scene.K.tolist(), "dist1": dist.tolist(), "dist2": dist.tolist(),
                                          "estimator": "weighted8pt", "threshold": 0.0}).json()
        assert_pose(result, scene, max_deg=0.1)


    def test_min_confident_answers_no_estimate_below_it_and_the_usual_one_at_it(self, client):
        # threshold 0: the estimate does not depend on what the untrained test network says, only the gate does.
        scene = essential_scene(seed=1, n=300, outlier_ratio=0.2, noise_px=0.3)
        usual = client.post(ROUTE, json=body(scene, estimator="magsac", threshold=0.0)).json()
        confident = int(np.count_nonzero(np.asarray(usual["inlier_probability"]) >= 0.5))
        skipped = client.post(ROUTE, json=body(scene, estimator="magsac", threshold=0.0,
                                               min_confident=confident + 1))
        assert skipped.status_code == 200, skipped.text
        result = skipped.json()
        assert result["essential"] is None and result["rotation"] is None and result["model_inliers"] == []
        assert f"min_confident is {confident + 1}" in result["reason"]
        assert result["inlier_probability"] == usual["inlier_probability"] and result["num_inliers"] == 300
        at = client.post(ROUTE, json=body(scene, estimator="magsac", threshold=0.0, min_confident=confident)).json()
        assert at["reason"] is None
        assert_pose(at, scene)

    def test_confident_search_answers_as_the_pipeline_does_on_the_same_probabilities(self, bundled_server):
        # The search itself is tested in tests/pipelines/test_essential.py. Here, on the trained default net (the
        # untrained test nets are confident about no match, so the option would change nothing): 800 matches at 85 %
        # outliers, of which the net is confident about 32 to half of those it keeps. The pipeline, on the
        # probabilities the server returned (PoseLib's seed is fixed), gives other inliers with the option than
        # without, and the server's answer, single and batched, is the pipeline's with the option it was sent.
        from hdcore.pipelines.essential import estimate_essential, normalize_matches

        scene = essential_scene(seed=6, n=800, outlier_ratio=0.85, noise_px=0.5)
        x1, x2 = normalize_matches(scene.points1, scene.points2, scene.K)
        answers = {}
        with bundled_server.client() as client:
            meta = next(m for m in client.get("/v1/models").json()["models"] if m["name"] == CORRESPONDENCES_MODEL)
            for sent in (False, True):
                single = client.post(ROUTE, json=body(scene, confident_search=sent))
                batched = client.post(f"{ROUTE}/batch", json={"items": [body(scene, confident_search=sent)]})
                assert single.status_code == batched.status_code == 200, (single.text, batched.text)
                answers[sent] = (single.json(), batched.json()["results"][0])
        probability = np.asarray(answers[False][0]["inlier_probability"])
        kept = probability >= 0.05
        assert 32 <= np.count_nonzero(probability >= 0.5) <= kept.sum() / 2
        local = {sent: estimate_essential(x1, x2, probability, estimator="poselib_prosac", confident_search=sent,
                                          search_inliers=meta["estimator_search_inliers"]["poselib_prosac"])
                 for sent in (False, True)}
        assert set(local[True].model_inliers) != set(local[False].model_inliers)
        for sent, results in answers.items():
            for result in results:
                assert_pose(result, scene)
                assert result["model_inliers"] == local[sent].model_inliers.tolist()

class TestCorrespondencesBatch:
    def test_results_equal_single_requests_in_item_order(self, client):
        scenes = [essential_scene(seed=10 + i, n=60 + 30 * i, outlier_ratio=0.0) for i in range(3)]
        items = [body(scene, estimator="weighted8pt", threshold=0.0) for scene in scenes]
        results = client.post(f"{ROUTE}/batch", json={"items": items}).json()["results"]
        for scene, item, result in zip(scenes, items, results, strict=True):
            single = client.post(ROUTE, json=item).json()
            np.testing.assert_allclose(result["inlier_probability"], single["inlier_probability"], rtol=1e-5, atol=1e-6)
            assert_pose(result, scene, max_deg=1e-3)


class TestImages:
    def test_sift_matches_of_a_shifted_image_follow_the_shift(self, client):
        # Image 2 is image 1 moved 12 px right and 5 px down: every true match has points2 - points1 = (12, 5).
        image = textured_image(0)
        shifted = np.zeros_like(image)
        shifted[5:, 12:] = image[:-5, :-12]
        png1, png2 = (cv2.imencode(".png", im)[1].tobytes() for im in (image, shifted))
        params = {"K1": [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]], "max_features": 500, "matcher": "ratio"}
        response = client.post("/v1/essential/images", files={
            "image1": ("a.png", png1, "image/png"), "image2": ("b.png", png2, "image/png"),
            "params": (None, json.dumps(params))})
        assert response.status_code == 200, response.text
        result = response.json()
        points1, points2 = np.asarray(result["points1"]), np.asarray(result["points2"])
        assert result["num_correspondences"] == len(points1) == len(points2) >= 20
        assert len(result["inlier_probability"]) == len(points1)
        shift_ok = np.linalg.norm(points2 - points1 - [12, 5], axis=1) < 1.0
        assert shift_ok.mean() > 0.9
        assert {"decode", "matching", "total"} <= set(result["timing_ms"])

    def test_prosac_without_a_threshold_keeps_the_doubtful_matches(self, client):
        png = cv2.imencode(".png", textured_image(2))[1].tobytes()
        params = {"K1": [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]], "estimator": "poselib_prosac"}
        result = client.post("/v1/essential/images", files={
            "image1": ("a.png", png, "image/png"), "image2": ("b.png", png, "image/png"),
            "params": (None, json.dumps(params))}).json()
        probability = np.asarray(result["inlier_probability"])
        assert np.any((probability >= 0.05) & (probability < 0.5)), "0.05 and 0.5 must select differently"
        assert result["inliers"] == np.flatnonzero(probability >= 0.05).tolist()

    def test_jpeg_is_accepted(self, client):
        jpeg = cv2.imencode(".jpg", textured_image(1))[1].tobytes()
        response = client.post("/v1/essential/images", files={
            "image1": ("a.jpg", jpeg, "image/jpeg"), "image2": ("b.jpg", jpeg, "image/jpeg"),
            "params": (None, json.dumps({"K1": [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]}))})
        assert response.status_code == 200, response.text

    def test_multi_picture_jpeg_is_accepted(self, client):


        first, second = (Image.fromarray(textured_image(seed)) for seed in (1, 3))
        buffer = io.BytesIO()
        first.save(buffer, "MPO", save_all=True, append_images=[second])  # what phones and stereo cameras write
        mpo = buffer.getvalue()
        assert Image.open(io.BytesIO(mpo)).format == "MPO"
        response = client.post("/v1/essential/images", files={
            "image1": ("a.jpg", mpo, "image/jpeg"), "image2": ("b.jpg", mpo, "image/jpeg"),
            "params": (None, json.dumps({"K1": [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]}))})
        assert response.status_code == 200, response.text
        assert response.json()["num_correspondences"] >= 20  # the first picture was decoded

    def test_images_over_the_sift_limit_are_downscaled_and_matches_are_in_full_size_pixels(self, strict_client):
        # Strict server: HDCONV_MAX_SIFT_PIXELS = 20,000, so 240 x 320 images are shrunk by sqrt(20000/76800).
        # Image 2 is image 1 moved 16 px right and 8 px down; matches must show that shift in full-size pixels.
        image = textured_image(4)
        shifted = np.zeros_like(image)
        shifted[8:, 16:] = image[:-8, :-16]
        png1, png2 = (cv2.imencode(".png", im)[1].tobytes() for im in (image, shifted))
        params = {"K1": [[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]], "max_features": 500}
        response = strict_client.post("/v1/essential/images", files={
            "image1": ("a.png", png1, "image/png"), "image2": ("b.png", png2, "image/png"),
            "params": (None, json.dumps(params))})
        assert response.status_code == 200, response.text
        result = response.json()
        expected = int(320 * np.sqrt(20_000 / (320 * 240))) / 320  # the width actually used, over the full width
        np.testing.assert_allclose(result["image_scale"], [expected, expected], rtol=1e-9)
        points1, points2 = np.asarray(result["points1"]), np.asarray(result["points2"])
        assert len(points1) >= 10
        # One small-image pixel is 1 / scale (about 2) full-size pixels: the shift holds to about that.
        shift_ok = np.linalg.norm(points2 - points1 - [16, 8], axis=1) < 1.0 / expected
        assert shift_ok.mean() > 0.8
        assert points1[:, 0].max() > 200  # full-size coordinates, not the small image's (width ~163)


class TestCorrespondencesWithBundledModel:
    def test_trained_model_recovers_a_known_pose_at_40_percent_outliers(self, bundled_server):
        scene = essential_scene(seed=77, n=1000, outlier_ratio=0.4, noise_px=0.5)
        with bundled_server.client() as client:
            require_task(client, "essential")
            response = client.post(ROUTE, json=body(scene))  # default estimator, default threshold
        assert response.status_code == 200, response.text
        assert_pose(response.json(), scene)

    def test_default_keeps_the_true_matches_of_a_pair_152_degrees_around_an_object(self, bundled_server):
        # A test-split wide pair (unseen textures): cameras on opposite sides of an objects scene, 89 ratio-test
        # matches of which 34 are true; what an orbiting sequence's loop closure looks like. essential-sc, trained
        # on pairs under ~55 degrees apart, kept 6 % of the true matches here (rotation off by 158 degrees); the
        # default (essential-sc-wide) keeps 97 % and gets the rotation within about 6 degrees.
        (pair,) = generate_pairs("test", 1, start=5, wide_fraction=1.0)
        assert rotation_error_deg(pair.R, np.eye(3)) > 140 and pair.labels.sum() >= 20
        payload = {"points1": pair.points1.tolist(), "points2": pair.points2.tolist(), "K1": pair.K1.tolist(),
                   "K2": pair.K2.tolist()}
        with bundled_server.client() as client:
            require_task(client, "essential")
            response = client.post(ROUTE, json=payload)
        assert response.status_code == 200, response.text
        result = response.json()
        assert result["model"] == CORRESPONDENCES_MODEL
        kept = np.zeros(len(pair.labels), bool)
        kept[result["inliers"]] = True
        assert kept[pair.labels].mean() > 0.8
        assert rotation_error_deg(np.asarray(result["rotation"]), pair.R) < 15.0


class TestImagesWithBundledModels:
    def test_defaults_recover_the_pose_of_a_rendered_wide_rotation_pair(self, bundled_server):
        # A test-split render (unseen textures) of a landmark turned by 44 degrees, about a quarter of whose
        # mutual matches are true: what a client gets from /v1/essential/images sending only K1 and K2.
        rendered = render_pair(5656996068184018677, bank=SPLITS["test"])
        assert rotation_error_deg(rendered.R, np.eye(3)) > 40
        files = {f"image{i}": (f"{i}.png", cv2.imencode(".png", image)[1].tobytes(), "image/png")
                 for i, image in ((1, rendered.image1), (2, rendered.image2))}
        params = {"K1": rendered.camera1.K.tolist(), "K2": rendered.camera2.K.tolist()}
        with bundled_server.client(timeout=120) as client:
            require_task(client, "essential")
            response = client.post("/v1/essential/images", files={**files, "params": (None, json.dumps(params))})
        assert response.status_code == 200, response.text
        result = response.json()
        assert result["model"] == PREFERRED_MODELS[DEFAULT_MATCHER] and result["descriptor"] == "rootsift"
        assert result["num_correspondences"] > 500
        # the pipeline gets ~0.3 degrees here at every PoseLib seed; 2 leaves room for BLAS and OpenCV builds
        assert rotation_error_deg(np.asarray(result["rotation"]), rendered.R) < 2.0
        assert translation_angle_deg(np.asarray(result["translation"]), rendered.t) < 2.0
