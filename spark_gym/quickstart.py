"""``spark-gym quickstart``: the main job end to end, offline, on this machine's CPU.

Scripted expert demos of one Meta-World task (their frames are also the rollout video), SPARK post-training of a
small embedded encoder on that video, then behaviour cloning on the frozen features of the baseline encoder and of
the SPARK-adapted one, with the same demos and seeds, and the probe of each against the true state. Prints the
comparison table and writes ``results.json``, ``tables.md`` and ``bars.png``.

The default encoder has random weights (nothing can be downloaded here): the numbers show the pipeline working and
what post-training does to a random ViT on this task, not what SPARK does to a pretrained foundation model. Real
runs: ``--encoder clip-b16`` (or dinov2-b14, siglip-b16, theia-b16) with weights downloaded from the Hub, and
``benchmarks/paper.py --profile paper``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass
class QuickstartConfig:
    """Demos -> SPARK post-training -> BC with the baseline vs the SPARK encoder (about 14 minutes on 2 CPU cores)."""

    task: str = "SparkGym/Metaworld-drawer-open-v0"
    """A registered task with a scripted expert (``spark-gym envs --paper-only``)."""
    encoder: str = "vit-mini-random"
    """The encoder to start from: a preset, ``hf:<id>`` or a saved directory."""
    seeds: tuple[int, ...] = (100, 200)
    """BC training seeds (the same for both encoders)."""
    demos: int = 25
    """Expert demos (CortexBench: 25)."""
    post_steps: int = 300
    """SPARK post-training steps (32 pairs each)."""
    epochs: int = 40
    """BC epochs (CortexBench: 100; fewer here to fit the CPU budget)."""
    eval_every: int = 20
    """Epochs between online evaluations (CortexBench: 5)."""
    eval_episodes: int = 10
    """Episodes per evaluation (CortexBench: 25)."""
    horizon: int = 200
    """Evaluation episode length, env steps (Meta-World's own: 500; the scripted experts succeed by step ~90, and
    rendering every step is most of the CPU time)."""
    out_dir: str = "runs/quickstart"
    """Where everything goes; a rerun reuses the demos, the post-trained encoder and finished BC runs."""
    threads: int | None = None
    """torch threads (default: one per core); 1 when the CPU is shared with other jobs."""


def run(cfg: QuickstartConfig) -> dict[str, Any]:
    """Run the quickstart and return the study record (also in ``out_dir/results.json``)."""
    from rich.console import Console
    from rich.panel import Panel

    from .study import PostTraining, StudyConfig, run_study

    random_weights = cfg.encoder.endswith("-random")
    Console().print(
        Panel(
            f"encoder [bold]{cfg.encoder}[/]"
            + (" (random weights, embedded: nothing is downloaded)" if random_weights else "")
            + f" on [bold]{cfg.task}[/], BC seeds {list(cfg.seeds)}.\n"
            "Real runs use --encoder clip-b16 / dinov2-b14 / siglip-b16 with weights downloaded from the Hub"
            + (
                ", so read these numbers as the pipeline working, not as SPARK's effect on a foundation model."
                if random_weights
                else "."
            ),
            title="spark-gym quickstart: baseline vs SPARK",
        )
    )
    study = StudyConfig(
        tasks=(cfg.task,),
        encoder=cfg.encoder,
        conditions=("baseline", "spark"),
        preset="cortexbench-metaworld" if "Metaworld" in cfg.task else "paper",
        seeds=cfg.seeds,
        demos=cfg.demos,
        epochs=cfg.epochs,
        eval_every=cfg.eval_every,
        eval_episodes=cfg.eval_episodes,
        horizon=cfg.horizon,
        post=PostTraining(steps=cfg.post_steps),
        threads=cfg.threads,
        out_dir=cfg.out_dir,
    )
    return run_study(study)
