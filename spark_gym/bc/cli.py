"""``spark-gym bc``: behaviour cloning on one demo file, with a protocol preset (``BCProtocol``, taken whole:
``--protocol.epochs 10 --protocol.seeds 1 2``) whose defaults the preset and the demo file's suite choose."""

from __future__ import annotations

import argparse
import functools
import logging
from collections.abc import Callable
from typing import Literal

from .protocols import BCProtocol, default_preset, preset

log = logging.getLogger(__name__)

# The flat flags of the release before BCProtocol was taken whole; accepted, with a warning, for one release.
DEPRECATED_FLAGS = {
    "--seeds": "--protocol.seeds",
    "--epochs": "--protocol.epochs",
    "--steps": "--protocol.steps",
    "--eval-every": "--protocol.eval-every",
    "--eval-episodes": "--protocol.eval-episodes",
    "--num-demos": "--protocol.demos",
    "--image-size": "--protocol.image-size",
    "--centre-crop": "--protocol.centre-crop",
    "--chunk": "--protocol.chunk",
    "--horizon": "--protocol.horizon",
}
FALLBACK_PRESET = "cortexbench-metaworld"


def bc(
    demos: str,
    protocol: BCProtocol,
    preset: str = "auto",
    env: str | None = None,
    encoder: str = "vit-tiny-random",
    oracle: bool = False,
    out_dir: str = "runs/bc",
    num_envs: int = 5,
    vectorization: Literal["auto", "sync", "async"] = "auto",
    device: str = "cpu",
    cache_dir: str | None = None,
    progress: bool = True,
) -> None:
    """Behaviour cloning on frozen encoder features (or --oracle state) with online evaluation.

    Args:
        demos: a demo file (``spark-gym demos collect``).
        protocol: the protocol; its defaults are the preset's for the demo file's suite (shown here without
            ``--demos``: cortexbench-metaworld's). Giving one of ``epochs`` / ``steps`` unsets the other.
        preset: cortexbench-metaworld, cortexbench-dmc, r3m-kitchen, paper, or auto (the suite's standard one).
        env: the task; must match the demos (default: the demos' env).
        encoder: encoder preset, ``hf:<id>`` or a saved directory (e.g. a SPARK run's ``encoder/``).
        oracle: train on the simulator's low-dimensional state instead of pixels (the pipeline's ceiling).
        out_dir: where ``results.json``, ``curves.png`` and the agents go.
        num_envs: envs per evaluation batch.
        vectorization: evaluation envs in this process (sync) or one spawned process each (async); the same
            results either way; auto: async for pixels from 200 vector steps on 2+ cores, where it was faster
            (benchmarks/results/eval_speed.md).
        device: encoder device.
        cache_dir: the feature cache folder.
        progress: a progress bar over training.
    """
    from .report import print_table
    from .run import run_bc

    preset_for(demos, preset)  # the protocol's defaults came from it: a bad name or file is reported here
    result = run_bc(demos, protocol, encoder=None if oracle else encoder, env_id=env, out_dir=out_dir,
                    num_envs=num_envs, vectorization=vectorization, device=device, cache_dir=cache_dir,
                    progress=progress)  # fmt: skip
    print_table([result])


def preset_for(demos: str, name: str) -> BCProtocol:
    """The protocol preset ``name`` (``"auto"``: the suite's standard one) for the suite of the demo file."""
    from spark_gym.demos.storage import read_meta

    suite = read_meta(demos).suite
    return default_preset(suite) if name == "auto" else preset(name, suite)


def bc_args(args: list[str]) -> list[str]:
    """``args`` of ``spark-gym bc`` with the deprecated flat protocol flags renamed (a warning names each)."""
    out = []
    for arg in args:
        flag, eq, value = arg.partition("=")
        if flag in DEPRECATED_FLAGS:
            log.warning("spark-gym bc: %s is deprecated, use %s", flag, DEPRECATED_FLAGS[flag])
            arg = DEPRECATED_FLAGS[flag] + eq + value
        out.append(arg)
    return out


def bc_command(args: list[str]) -> Callable[..., None]:
    """:func:`bc` with the protocol defaults that ``args`` (``--demos``, ``--preset``) choose; without a readable
    demo file or with an unknown preset, cortexbench-metaworld's (:func:`bc` then reports the bad input)."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--demos")
    parser.add_argument("--preset", default="auto")
    known, _ = parser.parse_known_args(args)
    try:
        default = preset_for(known.demos, known.preset)
    except (ValueError, OSError, TypeError, KeyError):
        default = preset(FALLBACK_PRESET)
    given = {arg.partition("=")[0] for arg in args}
    if "--protocol.epochs" in given and "--protocol.steps" not in given:
        default = default.replace(epochs=default.epochs or 1, steps=None)
    elif "--protocol.steps" in given and "--protocol.epochs" not in given:
        default = default.replace(steps=default.steps or 1, epochs=None)
    return functools.partial(bc, protocol=default)
