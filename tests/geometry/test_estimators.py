"""hdcore.geometry.estimators: the Open3D adapters' seeding contract (reproducible seeded runs, unseeded ones never
touch the process-wide generator)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import open3d as o3d
import pytest

from hdcore.geometry.estimators import open3d_registration
from hdcore.geometry.estimators.open3d_registration import fgr, ransac
from hdcore.geometry.rigid import random_transform


def _pairs(seed: int, count: int = 300):
    rng = np.random.default_rng(seed)
    T = random_transform(rng, translation_range=1.0)
    source = rng.uniform(-1, 1, (count, 3))
    target = source @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.005, (count, 3))
    target[count // 2:] = rng.uniform(-1, 1, (count - count // 2, 3))  # half outliers
    return source, target, T


def test_seeded_ransac_is_reproducible_from_any_thread():
    source, target, T = _pairs(0)
    alone = ransac(source, target, 0.05, 2000, 0.999, seed=3)
    assert alone is not None and np.allclose(alone[:3, :3], T[:3, :3], atol=0.05)
    with ThreadPoolExecutor(4) as pool:  # the lock keeps seeding and sampling of each call together
        results = list(pool.map(lambda _: ransac(source, target, 0.05, 2000, 0.999, seed=3), range(4)))
    for result in results:
        np.testing.assert_allclose(result, alone, atol=1e-6)


def test_unseeded_calls_never_reseed_the_process_wide_generator(monkeypatch):
    def refuse(seed):
        raise AssertionError("an unseeded call reseeded Open3D's generator")

    monkeypatch.setattr(o3d.utility.random, "seed", refuse)
    source, target, T = _pairs(1)
    assert ransac(source, target, 0.05, 2000, 0.999) is not None
    assert np.all(np.isfinite(fgr(source, target, 0.05)))
    with pytest.raises(AssertionError, match="reseeded"):
        ransac(source, target, 0.05, 10, 0.999, seed=1)
    assert not open3d_registration._SEEDED_LOCK.locked()  # released on the way out
