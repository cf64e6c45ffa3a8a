"""Gymnasium wrappers that turn pixel observations into compact encoder features.

Installed as ``spark_gym.wrappers`` (the folder sits at the repository's top level). Importing it
loads gymnasium and numpy only; torch and the encoder load when a wrapper is built.
"""

from __future__ import annotations

from .observation import SparkObservationWrapper
from .vector import SparkVectorObservationWrapper

__all__ = ["SparkObservationWrapper", "SparkVectorObservationWrapper"]
