"""Transformation of cycles to equivalence targets (paper D): NLP with CasADi + IPOPT, the three-step method of paper C.

Public names are re-exported here; see :mod:`tasks.transform.core` for :func:`transform`.
"""

from tasks.transform.core import METHODS, TransformResult, max_accel_segment, targets_from_cycle, transform
from tasks.transform.problem import TARGET_KEYS, TransformOptions

__all__ = ["METHODS", "TARGET_KEYS", "TransformOptions", "TransformResult", "max_accel_segment",
           "targets_from_cycle", "transform"]
