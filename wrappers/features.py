"""Deprecated alias of the wrappers' private helpers (moved to ``_features``); use :mod:`spark_gym.wrappers`
(``FeaturePipeline``, ``PixelLayout``, ``resolve_layout``). Kept for one release."""

import warnings

from ._features import *  # noqa: F403
from ._features import AUTO, FeatureHistory, PixelLayout, assemble, feature_space, resolve_layout  # noqa: F401

warnings.warn("spark_gym.wrappers.features is deprecated; use spark_gym.wrappers (FeaturePipeline)",
              DeprecationWarning, stacklevel=2)  # fmt: skip
