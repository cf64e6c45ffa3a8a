"""What every benchmark script writes: one JSON record of its arguments, the machine and its results."""

from __future__ import annotations

import json
import os
import platform
from dataclasses import asdict
from pathlib import Path
from typing import Any

# One paper task per suite, for the benchmarks that compare suites side by side.
ONE_TASK_PER_SUITE = ("SparkGym/Metaworld-assembly-v0", "SparkGym/Kitchen-micro-open-v0", "SparkGym/DMC-walker-walk-v0")


def write_results(
    name: str,
    args: Any,
    rows: list[dict],
    out: str | Path,
    *,
    complete: bool = True,
    extra: dict[str, Any] | None = None,
    **machine: Any,
) -> Path:
    """Write ``{"benchmark", "args", "machine", "results", "complete"}`` (and ``extra``'s keys) to ``out``, atomically
    (a temporary file beside it, then ``os.replace``: a reader, or a kill mid-write, never sees half a file), and say
    where. Scripts that can be cut short write after every measured setting with ``complete=False``, then once more.

    Args:
        name: the benchmark's name.
        args: its dataclass of arguments.
        rows: one dict per measured case.
        out: JSON path (folders are created).
        complete: False while the script is still measuring (the rows so far).
        extra: more top-level keys (e.g. how far a script got, or which attempt produced the rows).
        machine: extra facts about the machine or libraries (torch version, threads, ...).
    """
    path = Path(out)
    record = {
        "benchmark": name,
        "args": asdict(args),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            **machine,
        },
        "results": rows,
        "complete": complete,
        **(extra or {}),
    }
    write_json_atomic(path, record)
    if complete:  # partial writes are silent: scripts that write after every setting would flood their logs
        print(f"wrote {path}")
    return path


def write_json_atomic(path: str | Path, data: Any) -> None:
    """``data`` as indented JSON at ``path`` (folders created), through a temporary file and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def link_inputs(source: Path, target: Path, folders: tuple[str, ...] = ("demos", "corpus")) -> None:
    """Let the study in ``target`` reuse the demos and corpus of the study in ``source`` (symlinks, made once), so
    runs compared side by side train and evaluate on the very same files."""
    target.mkdir(parents=True, exist_ok=True)
    for folder in folders:
        if (source / folder).exists() and not (target / folder).exists():
            os.symlink((source / folder).resolve(), target / folder)
