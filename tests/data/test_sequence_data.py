"""hdcore.data.sequence: orbit geometry against closed form, determinism, files, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from hdcore.data.sequence import load_sequence, orbit_cameras, render_sequence, write_sequence


def _K(width: int, height: int, focal: float = 100.0) -> np.ndarray:
    return np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1.0]])


class TestOrbit:
    def test_steps_wide_frames_and_look_at(self):
        cameras, wide, azimuth = orbit_cameras(np.random.default_rng(0), 13, _K(64, 48), 64, 48, step_deg=5.0,
                                               wide_deg=25.0, wide_every=6)
        np.testing.assert_array_equal(np.flatnonzero(wide), [6, 12])
        np.testing.assert_allclose(np.diff(azimuth), [5, 5, 5, 5, 5, 25, 5, 5, 5, 5, 5, 25])
        for camera, a in zip(cameras, np.deg2rad(azimuth), strict=True):
            np.testing.assert_allclose(camera.R_cw @ camera.R_cw.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(camera.R_cw) == pytest.approx(1.0)
            # the centre lies at the frame's azimuth, and the optical axis points at the scene centre (0, 0, 0.3)
            # up to the look-at jitter (sigma 0.1 m at ~5.5 m: well under 5 degrees)
            assert np.arctan2(camera.center[1], camera.center[0]) == pytest.approx(np.angle(np.exp(1j * a)))
            to_centre = np.array([0, 0, 0.3]) - camera.center
            cosine = camera.R_cw[2] @ to_centre / np.linalg.norm(to_centre)
            assert np.degrees(np.arccos(min(cosine, 1.0))) < 5.0
            assert camera.R_cw[1] @ [0, 0, 1] < 0  # image y (down) points down in the world (z up)


class TestRender:
    def test_deterministic_frames_and_files(self, tmp_path):
        first = render_sequence(1, 3, width=64, height=48, step_deg=10.0, wide_every=0)
        second = render_sequence(1, 3, width=64, height=48, step_deg=10.0, wide_every=0)
        assert len(first.images) == 3 and first.images[0].shape == (48, 64, 3)
        for a, b in zip(first.images, second.images, strict=True):
            np.testing.assert_array_equal(a, b)
        assert not np.array_equal(first.images[0], first.images[1])  # the camera moved
        images = write_sequence(first, tmp_path)
        assert sorted(p.name for p in images.iterdir()) == ["frame_000.png", "frame_001.png", "frame_002.png"]
        meta = load_sequence(tmp_path)
        np.testing.assert_allclose(meta["frames"][1]["R_cw"], first.cameras[1].R_cw)
        fx, fy, cx, cy = (float(v) for v in meta["colmap_pinhole"].split(","))
        K = first.cameras[0].K
        assert (fx, fy) == pytest.approx((K[0, 0], K[1, 1]), abs=1e-6)
        assert (cx, cy) == pytest.approx((K[0, 2] + 0.5, K[1, 2] + 0.5), abs=1e-6)  # COLMAP's pixel origin

    @pytest.mark.parametrize(
        ("kwargs", "message"),
        [({"num_frames": 1}, "num_frames"), ({"width": 16}, "width"), ({"kind": "street"}, "kind")],
    )
    def test_bad_arguments(self, kwargs, message):
        arguments = {"seed": 0, "num_frames": 2, **kwargs}
        with pytest.raises(ValueError, match=message):
            render_sequence(**arguments)
