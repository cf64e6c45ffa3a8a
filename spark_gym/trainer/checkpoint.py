"""Training checkpoints: atomic, verified writes, keep-last-K rotation, and refusal of a checkpoint from another run.

A checkpoint file appears complete or not at all: it is written to a temporary file in the same
folder, flushed to disk, then renamed over its final name (``os.replace`` is atomic on POSIX). Its SHA-256 goes to
``<name>.sha256`` before that rename, so damage after the write (a truncated copy, a flipped byte) is found on
resume: :func:`load_latest` names a damaged checkpoint and resumes from the newest good one. Temporary names carry
the writer's host and pid (:func:`spark_gym.files.staging_path`): the next write of a name removes the leftover of a
writer that was killed writing it.

These are the mechanism; what a run saves, when, and how it resumes is
:class:`~spark_gym.trainer.checkpointer.Checkpointer`.
"""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import torch

from spark_gym.files import remove_stale_staging, staging_path

LOG = logging.getLogger(__name__)

PATTERN = re.compile(r"^step-(\d{8})\.pt$")


def checkpoint_path(folder: Path, step: int) -> Path:
    return folder / f"step-{step:08d}.pt"


def list_checkpoints(folder: Path) -> list[Path]:
    """Complete checkpoints in ``folder``, oldest first (temporary files are ignored)."""
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := PATTERN.match(p.name))]
    return [p for _, p in sorted(found)]


def digest_path(path: Path) -> Path:
    """Where a checkpoint's SHA-256 is kept: ``step-00000100.pt.sha256``."""
    return path.with_name(path.name + ".sha256")


def file_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _new_staging(path: Path) -> tuple[int, Path]:
    """A new temporary file beside ``path`` (open for writing, mode 0600), after removing dead writers' ones."""
    remove_stale_staging(path)
    tmp = staging_path(path)
    return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), tmp


def _write_atomic(path: Path, write: Any) -> None:
    fd, tmp = _new_staging(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_atomic(state: dict[str, Any], path: Path) -> Path:
    """``torch.save(state)`` to ``path`` so that a crash mid-write never leaves a loadable partial file; its SHA-256
    is written beside it first (``digest_path``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _new_staging(path)
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(state, fh)
            fh.flush()
            os.fsync(fh.fileno())
        digest = file_digest(Path(tmp))
        _write_atomic(digest_path(path), lambda fh: fh.write(digest.encode()))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def rotate(folder: Path, keep_last: int) -> None:
    """Delete all but the newest ``keep_last`` checkpoints, their digests, and digests left without a checkpoint."""
    for old in list_checkpoints(folder)[:-keep_last] if keep_last > 0 else []:
        old.unlink(missing_ok=True)
        digest_path(old).unlink(missing_ok=True)
    for digest in folder.glob("step-*.pt.sha256"):
        if not digest.with_suffix("").exists():
            digest.unlink(missing_ok=True)


def read_verified(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """``(state, None)`` when ``path`` reads back intact, else ``(None, why)``: its digest differs from the one
    written with it, or torch cannot read it (a checkpoint written before digests existed has only that check)."""
    try:
        recorded = digest_path(path)
        if recorded.exists():
            actual = file_digest(path)
            if recorded.read_text().strip() != actual:
                return None, f"its SHA-256 {actual[:12]}... differs from the one written with it"
        return torch.load(path, map_location="cpu", weights_only=False), None
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as exc:
        return None, f"torch cannot read it: {type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"


def damage(path: Path) -> str | None:
    """Why ``path`` cannot be trusted, or ``None`` if it reads back intact (see :func:`read_verified`)."""
    return read_verified(path)[1]


def load_latest(folder: Path, fingerprint: dict[str, Any], *, main: bool = True) -> tuple[dict[str, Any], Path] | None:
    """The newest good checkpoint of ``folder`` and its path, or ``None`` when there is none.

    A damaged one is named in a warning and skipped: training resumes from the one before it and writes the lost
    steps' checkpoints again. The main process (``main``) renames damaged files to ``<name>.damaged`` (kept for a
    look, out of rotation's way: left in place they would hold rotation's slots and push out new good checkpoints).

    Raises:
        RuntimeError: every checkpoint in ``folder`` is damaged (the message names them and the fix).
        ValueError: the newest good checkpoint comes from another run (see :func:`load`).
    """
    damaged = []
    for path in reversed(list_checkpoints(folder)):
        state, problem = read_verified(path)
        if state is not None:
            if damaged:
                LOG.warning("resuming from %s, the newest good checkpoint", path)
            return check_fingerprint(state, path, fingerprint), path
        LOG.warning("checkpoint %s is damaged (%s); trying the one before it", path, problem)
        damaged.append(path)
        if main:
            path.replace(path.with_name(path.name + ".damaged"))
            digest_path(path).unlink(missing_ok=True)
    if damaged:
        names = ", ".join(p.name for p in damaged)
        raise RuntimeError(
            f"every checkpoint in {str(folder)!r} is damaged ({names}; kept as *.damaged); train from the start "
            "with resume=False or a new out_dir"
        )
    return None


def load(path: Path, fingerprint: dict[str, Any]) -> dict[str, Any]:
    """Load a checkpoint and check that it belongs to a run with the same ``fingerprint``.

    Raises:
        ValueError: the checkpoint comes from another encoder or an incompatible config; the message
            lists the differing fields and the fix.
    """
    return check_fingerprint(torch.load(path, map_location="cpu", weights_only=False), path, fingerprint)


def check_fingerprint(state: dict[str, Any], path: Path, fingerprint: dict[str, Any]) -> dict[str, Any]:
    """``state`` if it was saved by a run with this ``fingerprint``; ``ValueError`` naming the differences if not."""
    theirs = state.get("fingerprint", {})
    diff = {k: (theirs.get(k), v) for k, v in fingerprint.items() if theirs.get(k) != v}
    if diff:
        shown = "; ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in diff.items())
        raise ValueError(
            f"checkpoint {str(path)!r} is from another run ({shown}). Resume with the same encoder and config, "
            "pass a new out_dir, or set resume=False to start over"
        )
    return state
