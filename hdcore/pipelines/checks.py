"""The pipelines' input checks for the callers above them (the service): ``hdcore.geometry.checks``' error types
and the array checks a request's fields need before they become a pipeline's validated inputs.

The service may import only pipelines, inference, checkpoints and tasks; this module is its door to the one checks
module (``CheckError`` naming the field, ``TooMany`` for a size bound).
"""

from __future__ import annotations

from hdcore.geometry.checks import CheckError, TooMany, array, probabilities

__all__ = ["CheckError", "TooMany", "array", "probabilities"]
