"""Task facts: the one home of the names, dimensions, ranks, estimators and thresholds every layer agrees on.

Schemas, the command line, training and evaluation derive their choices from here instead of repeating them, so a
new task, estimator or matcher is added in one place (docs/architecture.md, "Where things go"). This module imports
nothing from hdcore: it sits below every layer.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

__all__ = [
    "DEFAULT_ESSENTIAL_ESTIMATOR",
    "DEFAULT_MATCHER",
    "DESCRIPTORS",
    "DESCRIPTOR_LABELS",
    "DEFAULT_REGISTRATION_ESTIMATOR",
    "ESSENTIAL_DIMENSION",
    "ESSENTIAL_ESTIMATORS",
    "MATCHERS",
    "PROBABILITY_THRESHOLD",
    "PROSAC_THRESHOLD",
    "REGISTRATION_DIMENSION",
    "REGISTRATION_ESTIMATORS",
    "RRE_MAX_DEG",
    "RTE_MAX",
    "SUBSPACE_COUNTS",
    "SUBSPACE_DIMS",
    "SUBSPACE_RANK",
    "SUBSPACE_TASKS",
    "TASKS",
    "TASK_DIMENSIONS",
]

# ----------------------------------------------------------------------------------------------------- tasks
TASKS = ("line", "plane", "registration", "essential")
SUBSPACE_TASKS = ("line", "plane")
SUBSPACE_DIMS = (4, 8, 16, 24, 32)  # the paper's Table 1 / 2 dimensions
SUBSPACE_RANK: Mapping[str, int] = MappingProxyType({"line": 1, "plane": 2})  # k of the k-dim affine subspace
# (inliers, points) per sample of the DESIGN.md synthetic spec: the paper's inlier ratios.
SUBSPACE_COUNTS: Mapping[str, Mapping[int, tuple[int, int]]] = MappingProxyType(
    {
        "line": MappingProxyType(
            {4: (1_559, 10_000), 8: (554, 10_000), 16: (275, 10_000), 24: (40, 10_000), 32: (7, 10_000)}
        ),
        "plane": MappingProxyType(
            {4: (5_992, 20_000), 8: (1_614, 20_000), 16: (68, 20_000), 24: (10, 100_000), 32: (5, 100_000)}
        ),
    }
)
REGISTRATION_DIMENSION = 6  # a 3D-3D correspondence (x, x') is a 6-D point
ESSENTIAL_DIMENSION = 4  # a 2D-2D match (x1, x2) in normalized coordinates is a 4-D point
# The spatial dimension D of each task's network; line / plane nets exist for every SUBSPACE_DIMS value.
TASK_DIMENSIONS: Mapping[str, tuple[int, ...]] = MappingProxyType(
    {"line": SUBSPACE_DIMS, "plane": SUBSPACE_DIMS, "registration": (REGISTRATION_DIMENSION,),
     "essential": (ESSENTIAL_DIMENSION,)}
)

# ------------------------------------------------------------------------------------------- registration
REGISTRATION_ESTIMATORS = ("procrustes", "ransac", "fgr", "none")
DEFAULT_REGISTRATION_ESTIMATOR = "procrustes"
RRE_MAX_DEG = 15.0  # degrees: 3DMatch success threshold on the rotation error (DESIGN.md)
RTE_MAX = 0.30  # metres: 3DMatch success threshold on the translation error (DESIGN.md)

# ----------------------------------------------------------------------------------------------- two-view
ESSENTIAL_ESTIMATORS = ("weighted8pt", "magsac", "ransac", "poselib", "poselib_prosac")
# The measured best (docs/results/essential.md; DESIGN.md): PoseLib LO-RANSAC with PROSAC sampling by probability.
DEFAULT_ESSENTIAL_ESTIMATOR = "poselib_prosac"
MATCHERS = ("ratio", "nn", "mutual_nn", "mutual_ratio", "top2")
# /v1/essential/images: mutual nearest neighbours, filtered by the net trained on them (essential-mnn-sc-hybrid, now
# its RootSIFT version): the best pose AUC@10 on the 30 held-out training pairs 770-799, 0.697 against 0.646 for the
# ratio test + essential-sc and 0.678 for the ratio test + PoseLib (docs/results/essential_nn.md, "Update 3").
DEFAULT_MATCHER = "mutual_nn"
# Keypoint descriptors of /v1/essential/images: SIFT, or RootSIFT (Arandjelovic & Zisserman 2012). A network's
# checkpoint names the one its training matches used (metadata ``descriptor``); a request that names none gets it.
DESCRIPTORS = ("sift", "rootsift")
DESCRIPTOR_LABELS = {"sift": "SIFT", "rootsift": "RootSIFT"}  # as row labels and data descriptions write them

# ------------------------------------------------------------------------------------------- probabilities
PROBABILITY_THRESHOLD = 0.5  # inlier probability threshold unless a checkpoint or estimator says otherwise
# Probability threshold that suits PROSAC ordering: keep every match the network does not clearly reject and let
# the ordering put the confident ones first.
PROSAC_THRESHOLD = 0.05
