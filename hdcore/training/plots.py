"""Figures shared by training and evaluation: Fig. 4's training curves and the line / plane method names.

Plots use matplotlib's object API (``matplotlib.figure.Figure``), so importing this module selects no backend and
touches no global pyplot state.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType

import numpy as np
from matplotlib.figure import Figure

__all__ = ["METHOD_NAMES", "ordered_methods", "plot_training_curves"]

# Display names of the line / plane methods, in table and legend order.
METHOD_NAMES: Mapping[str, str] = MappingProxyType(
    {
        "ours": "Ours (HD ConvNet)",
        "ours_1grid": "Ours, one grid (no shift ensemble)",
        "paper": "Paper protocol (ours, occupancy only)",
        "pointnet": "PointNet",
        "deepsets_bn": "DeepSets + BN",
        "deepsets_in": "DeepSets + IN",
        "yi": "Yi et al.",
    }
)


def ordered_methods(predictors: Mapping[str, object]) -> list[str]:
    """The keys of ``predictors``: those of :data:`METHOD_NAMES` first, in its order, then the others."""
    known = [m for m in METHOD_NAMES if m in predictors]
    return known + [m for m in predictors if m not in METHOD_NAMES]


def plot_training_curves(logs: Mapping[str, Sequence[Mapping[str, float]]], path: str | os.PathLike) -> Path:
    """Fig. 4: validation precision, recall and F1 per epoch, one curve per method.

    Args:
        logs: method name (:data:`METHOD_NAMES` keys or any) -> per-epoch entries, each a mapping with
            ``epoch``, ``precision``, ``recall`` and ``f1`` (extra keys ignored), e.g. the training loop's
            JSON log.
        path: where to write the PNG; its folder is created if missing.

    Returns:
        The PNG path.

    Raises:
        ValueError: empty logs, or an entry missing a key or holding a non-finite value.
    """
    if not logs:
        raise ValueError("logs must hold at least one method")
    keys = ("epoch", "precision", "recall", "f1")
    curves: dict[str, np.ndarray] = {}
    for method, entries in logs.items():
        if len(entries) == 0:
            raise ValueError(f"logs[{method!r}] must hold at least one epoch")
        for i, entry in enumerate(entries):
            missing = [k for k in keys if k not in entry]
            if missing:
                raise ValueError(f"logs[{method!r}][{i}] is missing {missing}")
        table = np.array([[float(entry[k]) for k in keys] for entry in entries])
        if not np.all(np.isfinite(table)):
            raise ValueError(f"logs[{method!r}] holds NaN or inf")
        curves[method] = table[np.argsort(table[:, 0], kind="stable")]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure = Figure(figsize=(11, 3.4), layout="constrained")
    axes = figure.subplots(1, 3, sharey=True)
    for ax, column, title in zip(
        axes, (1, 2, 3), ("validation precision", "validation recall", "validation F1"), strict=False
    ):
        for method in ordered_methods(curves):
            table = curves[method]
            ax.plot(
                table[:, 0],
                table[:, column],
                marker="o",
                markersize=2.5,
                linewidth=1.2,
                label=METHOD_NAMES.get(method, method),
            )
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("epoch")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    figure.savefig(path, dpi=130)
    return path
