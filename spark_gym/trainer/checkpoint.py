"""Training checkpoints: atomic writes, keep-last-K rotation, and refusal of a checkpoint from another run.

A checkpoint file appears complete or not at all: it is written to a temporary file in the same
folder, flushed to disk, then renamed over its final name (``os.replace`` is atomic on POSIX).
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path
from typing import Any

import torch

PATTERN = re.compile(r"^step-(\d{8})\.pt$")


def checkpoint_path(folder: Path, step: int) -> Path:
    return folder / f"step-{step:08d}.pt"


def list_checkpoints(folder: Path) -> list[Path]:
    """Complete checkpoints in ``folder``, oldest first (temporary files are ignored)."""
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := PATTERN.match(p.name))]
    return [p for _, p in sorted(found)]


def save_atomic(state: dict[str, Any], path: Path) -> Path:
    """``torch.save(state)`` to ``path`` so that a crash mid-write never leaves a loadable partial file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(state, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def rotate(folder: Path, keep_last: int) -> None:
    """Delete all but the newest ``keep_last`` checkpoints."""
    for old in list_checkpoints(folder)[:-keep_last] if keep_last > 0 else []:
        old.unlink(missing_ok=True)


def load(path: Path, fingerprint: dict[str, Any]) -> dict[str, Any]:
    """Load a checkpoint and check that it belongs to a run with the same ``fingerprint``.

    Raises:
        ValueError: the checkpoint comes from another encoder or an incompatible config; the message
            lists the differing fields and the fix.
    """
    state = torch.load(path, map_location="cpu", weights_only=False)
    theirs = state.get("fingerprint", {})
    diff = {k: (theirs.get(k), v) for k, v in fingerprint.items() if theirs.get(k) != v}
    if diff:
        shown = "; ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in diff.items())
        raise ValueError(
            f"checkpoint {str(path)!r} is from another run ({shown}). Resume with the same encoder and config, "
            "pass a new out_dir, or set resume=False to start over"
        )
    return state
