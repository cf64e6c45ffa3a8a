"""``spark-gym quickstart``: the main job end to end, offline, on this machine's CPU.

Scripted expert demos of one Meta-World task; SPARK post-training of a small pretrained encoder that ships in the
package (``vit-mini-sim``) on rollout video of *other* Meta-World tasks (the paper tasks held out, as Kinetics holds
no robot task); then behaviour cloning on the frozen features of the baseline encoder and of the SPARK-adapted one,
with the same demos and seeds, and the probe of each against the true state. Prints the comparison table with IQM
and 95% bootstrap confidence intervals and writes ``results.json``, ``tables.md`` and ``bars.png``.

``vit-mini-sim`` was pretrained here from scratch (its model card: ``spark-gym encoders``, ``card.json``), so it is
a small foundation model of this simulated world, not CLIP or DINOv2: nothing can be downloaded here. Real runs:
``--encoder clip-b16`` (or dinov2-b14, siglip-b16, theia-b16) with weights downloaded from the Hub, and
``benchmarks/paper.py --profile paper``; ``--encoder vit-mini-random`` is the random-weight twin.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .study import StudyConfig


@dataclass
class QuickstartConfig:
    """Demos -> SPARK post-training -> BC with the baseline vs the SPARK encoder (about 12 minutes on 2 CPU cores)."""

    task: str = "SparkGym/Metaworld-hammer-v0"
    """A registered task with a scripted expert (``spark-gym envs --paper-only``). Hammer, because the pretrained
    encoder's frozen baseline already solves drawer-open (96.7%), which leaves post-training nothing to show."""
    encoder: str = "vit-mini-sim"
    """The encoder to start from: a preset, ``hf:<id>`` or a saved directory."""
    seeds: tuple[int, ...] = (100, 200, 300)
    """BC training seeds (the same for both encoders)."""
    demos: int = 25
    """Expert demos (CortexBench: 25)."""
    post_steps: int = 300
    """SPARK post-training steps (32 pairs each)."""
    corpus_tasks: int = 15
    """Non-paper Meta-World tasks whose rollouts are the post-training video (4 clips each)."""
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
    """The ``spark-gym quickstart`` command: a banner, the study with its status lines shown, then its tables.
    Returns the study record (also in ``out_dir/results.json``)."""
    from rich.console import Console
    from rich.panel import Panel

    from spark_gym.errors import show_status_lines

    from .study import run_study
    from .study.tables import print_tables, tables_title

    show_status_lines()
    Console().print(
        Panel(
            f"encoder [bold]{cfg.encoder}[/] {describe_encoder(cfg.encoder)} on [bold]{cfg.task}[/], BC seeds "
            f"{list(cfg.seeds)}; post-training video: rollouts of {cfg.corpus_tasks} other Meta-World tasks.\n"
            "Real runs use --encoder clip-b16 / dinov2-b14 / siglip-b16 with weights downloaded from the Hub.",
            title="spark-gym quickstart: baseline vs SPARK",
        )
    )
    record = run_study(study_config(cfg))
    print_tables(record, title=tables_title(record))
    return record


def study_config(cfg: QuickstartConfig) -> StudyConfig:
    """The ``StudyConfig`` the quickstart runs: baseline vs SPARK on ``cfg.task``."""
    from .study import PostTraining, StudyConfig

    return StudyConfig(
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
        # At the 64 px of the shipped encoder, frames are rendered as its pretraining corpus was: whole, uncropped.
        centre_crop=False,
        post=PostTraining(steps=cfg.post_steps, video="corpus", corpus_tasks=cfg.corpus_tasks),
        threads=cfg.threads,
        out_dir=cfg.out_dir,
    )


def describe_encoder(spec: str) -> str:
    """What the encoder is, in a phrase for the banner (from a shipped preset's model card)."""
    from .encoders.registry import PRESETS, model_card

    preset = PRESETS.get(spec)
    if preset is None:
        return ""
    if preset.is_random:
        return (
            "(random weights, embedded: read the numbers as the pipeline working, not as SPARK's effect on a "
            "foundation model)"
        )
    card = model_card(spec)
    if card is None:
        return "(pretrained)"
    data = card["data"]
    r2 = card.get("probe", {}).get("mean_r2", {})
    probe = (
        f"; held-out probe R^2 {r2['pretrained']:.3f} vs {r2['random']:.3f} for its random-weight twin"
        if {"pretrained", "random"} <= set(r2)
        else ""
    )
    return (
        f"({card['architecture']} pretrained here from scratch with {card['objective']}, {card['train']['steps']} "
        f"steps, on {data['frames']} frames of {len(data['tasks'])} non-paper tasks; shipped, nothing downloaded"
        f"{probe})"
    )
