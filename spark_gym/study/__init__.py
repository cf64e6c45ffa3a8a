"""Studies: post-train an encoder (SPARK, MAE, SiamMAE), then measure it the paper's way (behaviour cloning on its
frozen features and a ridge probe of the true state) against the frozen baseline. ``spark-gym quickstart`` and
``benchmarks/paper.py`` run one.

Example:
    >>> from spark_gym.study import StudyConfig, run_study
    >>> record = run_study(StudyConfig(tasks=("SparkGym/Metaworld-drawer-open-v0",), seeds=(100,)))
"""

from __future__ import annotations

from .config import CONDITIONS, StudyConfig, protocol_for
from .launch import LaunchConfig
from .run import StudyTasksFailed, run_studies, run_study
from .steps import PostTraining
from .tables import bar_plot, load_results, results_markdown, suite_table

__all__ = [
    "CONDITIONS",
    "LaunchConfig",
    "PostTraining",
    "StudyConfig",
    "StudyTasksFailed",
    "bar_plot",
    "load_results",
    "protocol_for",
    "results_markdown",
    "run_studies",
    "run_study",
    "suite_table",
]
