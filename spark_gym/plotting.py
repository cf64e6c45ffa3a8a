"""Figures for result files, drawn without pyplot so the caller's matplotlib backend is left alone."""

from __future__ import annotations

from typing import Any


def subplots(columns: int, figsize: tuple[float, float]) -> tuple[Any, Any] | None:
    """A ``matplotlib.figure.Figure`` with one row of ``columns`` axes (a 1 x columns array), or ``None``
    without matplotlib.

    The figure belongs to no pyplot backend (nothing to close, works headless and in notebooks without
    switching their backend); write it with ``fig.savefig(path)``.
    """
    try:
        from matplotlib.figure import Figure
    except ImportError:
        return None
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(1, columns, squeeze=False)
