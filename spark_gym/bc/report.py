"""BC results for people: a terminal table in the paper's format and success-vs-training plots."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..plotting import subplots


def _percent(value: float, metric: str) -> str:
    return f"{value:.3f}" if metric == "score" else f"{100 * value:.1f}"


def format_table(results: list[Any], title: str = "behaviour cloning") -> Any:
    """A rich table, one row per (env, encoder): best and final over training, mean +- std over seeds (success
    in %)."""
    from rich.table import Table

    table = Table(title=title)
    for column in ("env", "encoder", "metric", "best", "final", "seeds", "samples"):
        table.add_column(column, justify="right" if column in ("best", "final", "seeds", "samples") else "left")
    for r in results:
        table.add_row(
            r.env_id,
            r.encoder,
            r.metric,
            f"{_percent(r.best_mean, r.metric)} ± {_percent(r.best_std, r.metric)}",
            f"{_percent(r.final_mean, r.metric)} ± {_percent(r.final_std, r.metric)}",
            str(len(r.seeds)),
            str(r.train_samples),
        )
    return table


def result_line(result: Any) -> str:
    """One result in a line (a status line for logs): env, encoder, best and final mean +- std over seeds."""
    r = result
    return (
        f"{r.env_id}, {r.encoder}: {r.metric} best {_percent(r.best_mean, r.metric)} ± {_percent(r.best_std, r.metric)}"
        f", final {_percent(r.final_mean, r.metric)} ± {_percent(r.final_std, r.metric)} ({len(r.seeds)} seeds, "
        f"{r.train_samples} samples)"
    )


def print_table(results: list[Any], title: str = "behaviour cloning") -> None:
    """Print :func:`format_table` to the terminal; for command lines (``run_bc`` returns its result and prints
    nothing)."""
    from rich.console import Console

    Console(width=160).print(format_table(results, title))


def plot_curves(results: list[Any], path: str | Path) -> Path | None:
    """Metric vs training epoch/step, one line per seed, one panel per result; ``None`` without matplotlib."""
    made = subplots(len(results), figsize=(4.5 * len(results), 3.2))
    if made is None:
        return None
    fig, axes = made
    for ax, r in zip(axes[0], results, strict=True):
        for seed in r.seeds:
            unit = "step" if seed.curve and "step" in seed.curve[0] else "epoch"
            ax.plot(
                [c[unit] for c in seed.curve], [c[r.metric] for c in seed.curve], marker="o", label=f"seed {seed.seed}"
            )
            ax.set_xlabel(unit)
        ax.set_ylabel(r.metric)
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{r.env_id.split('/')[-1]}\n{r.encoder}", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path
