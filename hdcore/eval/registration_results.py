"""The rows of Table 3 (:data:`METHODS`) and the result records of a registration evaluation.

:mod:`hdcore.eval.registration` runs the rows and :mod:`hdcore.eval.registration_report` writes them out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Protocol

import numpy as np

from hdcore.inference import NetworkInput

__all__ = ["METHODS", "Method", "MethodSummary", "PairResult", "RegistrationEvaluation", "SupportsPredict"]


@dataclass(frozen=True)
class Method:
    """One row of Table 3.

    Attributes:
        label: the row's name.
        network: ``None`` (all FPFH correspondences), ``"ours"`` or ``"yi"`` (the predictor filtering them).
        estimator: ``"fgr"``, ``"ransac"`` or ``"procrustes"`` (``estimate_transform``'s names).
        ransac_iterations: RANSAC's hypothesis budget (also the safeguard's for ``"procrustes"``).
    """

    label: str
    network: str | None
    estimator: str
    ransac_iterations: int = 100_000


METHODS: Mapping[str, Method] = MappingProxyType(
    {
        "fpfh_fgr": Method("FPFH + FGR", None, "fgr"),
        "fpfh_ours_fgr": Method("FPFH + Ours + FGR", "ours", "fgr"),
        "fpfh_ransac_4m": Method("FPFH + RANSAC (4M)", None, "ransac", 4_000_000),
        "fpfh_ransac_100k": Method("FPFH + RANSAC (100k)", None, "ransac", 100_000),
        "fpfh_ours_ransac": Method("FPFH + Ours + RANSAC", "ours", "ransac", 100_000),
        "fpfh_ours_procrustes": Method("FPFH + Ours + Procrustes", "ours", "procrustes", 100_000),
        "fpfh_yi_ransac": Method("FPFH + Yi et al. + RANSAC", "yi", "ransac", 100_000),
    }
)


class SupportsPredict(Protocol):
    """Anything with ``predict(list[NetworkInput]) -> list[float [N_i] probabilities]`` (e.g. Predictor)."""

    def predict(self, items: list[NetworkInput]) -> list[np.ndarray]: ...


@dataclass(frozen=True)
class PairResult:
    """One method on one pair.

    Attributes:
        pair: the pair's name. method: the ``METHODS`` key.
        success: registration success under the pair's thresholds (False without a transform).
        rre_deg, rte: rotation error (degrees) and translation error (metres); NaN without a transform.
        seconds: network + estimator wall time. network_seconds: the predictor's share (0 without one).
        num_input: correspondences the estimator received. input_inlier_ratio: their GT inlier fraction.
        estimator: the estimator actually used (``"ransac"`` when the Procrustes safeguard fired).
        reason: why no transform was estimated (None otherwise).
        ransac_validations: hypotheses Open3D validated (None when RANSAC did not run).
        ransac_hypotheses: hypotheses Open3D's confidence criterion allows at the final inlier ratio,
            capped at the budget (None when RANSAC did not run).
        precision, recall, f1: the network's, at the threshold (NaN without a network).
    """

    pair: str
    method: str
    success: bool
    rre_deg: float
    rte: float
    seconds: float
    network_seconds: float
    num_input: int
    input_inlier_ratio: float
    estimator: str
    reason: str | None
    ransac_validations: int | None
    ransac_hypotheses: int | None
    precision: float
    recall: float
    f1: float


@dataclass(frozen=True)
class MethodSummary:
    """One method over one dataset (what a Table-3 row shows)."""

    method: str
    label: str
    pairs: int
    success_rate: float
    rre_mean_success: float
    rte_mean_success: float
    rre_median: float
    rte_median: float
    seconds_mean: float
    seconds_median: float
    input_inlier_ratio_mean: float
    precision: float
    recall: float
    f1: float
    safeguard_rate: float
    ransac_validations_mean: float
    ransac_hypotheses_mean: float


@dataclass(frozen=True)
class RegistrationEvaluation:
    """What :func:`evaluate` measured and wrote.

    Attributes:
        summaries: ``summaries[dataset][method]``.
        results: ``results[dataset]``: every :class:`PairResult`.
        feature_seconds: ``feature_seconds[dataset]``: mean FPFH time per pair (shared by all rows).
        skipped: methods not run, with the reason.
        markdown_path, json_path: the written files. figure_path: the Fig.-6 PNG, or None.
        calibration: ECE before / after calibration per dataset and the reliability PNG, or None.
    """

    summaries: Mapping[str, Mapping[str, MethodSummary]]
    results: Mapping[str, Sequence[PairResult]]
    feature_seconds: Mapping[str, float]
    skipped: Mapping[str, str]
    markdown_path: Path
    json_path: Path
    figure_path: Path | None = field(default=None)
    calibration: Mapping | None = field(default=None)
