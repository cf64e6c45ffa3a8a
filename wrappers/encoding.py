"""Deprecated alias of the wrappers' private encoder helper (moved to ``_encoding``); use
``spark_gym.wrappers.FeaturePipeline.encode``. Kept for one release."""

import warnings

from ._encoding import FrameEncoder, shared_encoder  # noqa: F401

warnings.warn("spark_gym.wrappers.encoding is deprecated; use spark_gym.wrappers.FeaturePipeline",
              DeprecationWarning, stacklevel=2)  # fmt: skip
