"""The names of a study's table rows: a condition, and its feature kind when that is not CLS."""

from __future__ import annotations

BASELINE = "baseline"


def row_label(condition: str, kind: str) -> str:
    """A table row's name: the condition, with the feature kind when it is not CLS (``baseline (tokens:4x4)``)."""
    return condition if kind == "cls" else f"{condition} ({kind})"


def kind_of(label: str) -> str:
    """A row's feature kind, read from its name (``spark (tokens:4x4)`` -> ``tokens:4x4``; ``spark`` -> ``cls``)."""
    _, bracket, kind = label.partition(" (")
    return kind[:-1] if bracket and kind.endswith(")") else "cls"


def baseline_of(label: str) -> str:
    """The row a row is compared with: the baseline of its own feature kind (``spark (tokens:4x4)`` ->
    ``baseline (tokens:4x4)``; ``spark`` -> ``baseline``)."""
    return row_label(BASELINE, kind_of(label))
