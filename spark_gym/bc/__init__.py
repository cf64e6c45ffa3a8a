"""Behaviour cloning on frozen encoder features (or the oracle state), with the evaluation protocols of
CortexBench (Meta-World, DMC), R3M (Kitchen) and the SPARK paper.

Example:
    >>> from spark_gym.bc import preset, run_bc
    >>> protocol = preset("cortexbench-metaworld").replace(seeds=(100,), epochs=20, eval_every=10)
    >>> result = run_bc("demos/Metaworld-drawer-open-v0.hdf5", protocol, encoder="vit-tiny-random")
    >>> result.best_mean, result.final_mean     # success at the last step, mean over seeds
    >>> agent = BCAgent.load(result.agents[0])   # the first seed's final policy, ready to act
    >>> evaluate_agent(agent, episodes=10).success_last
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import lazy_loader

if TYPE_CHECKING:
    from .agent import AgentConfig, BCAgent
    from .evaluate import EvalResult, evaluate_agent
    from .protocols import PRESET_NAMES, BCProtocol, default_preset, preset
    from .run import BCResult, run_bc

# Loaded on first use (PEP 562, lazy_loader): the command line and the config modules need no torch.
__getattr__, __dir__, _ = lazy_loader.attach(
    __name__,
    submod_attrs={
        "agent": ["AgentConfig", "BCAgent"],
        "evaluate": ["EvalResult", "evaluate_agent"],
        "protocols": ["BCProtocol", "PRESET_NAMES", "default_preset", "preset"],
        "run": ["BCResult", "run_bc"],
    },
)

__all__ = [
    "PRESET_NAMES",
    "AgentConfig",
    "BCAgent",
    "BCProtocol",
    "BCResult",
    "EvalResult",
    "default_preset",
    "evaluate_agent",
    "preset",
    "run_bc",
]
