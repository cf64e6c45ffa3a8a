"""Errors raised by spark-gym, each naming the problem and the fix."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any


class DependencyNotInstalled(ImportError):
    """An optional dependency is missing; the message says which extra installs it."""


class EncoderLoadError(OSError):
    """An encoder could not be loaded (offline hub, a directory that is not an encoder, a mismatch)."""


def require(module: str, extra: str) -> object:
    """Import ``module`` or raise :class:`DependencyNotInstalled` naming ``pip install "spark-gym[extra]"``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise DependencyNotInstalled(
            f'{module!r} is not installed; it comes with the {extra!r} extra: pip install "spark-gym[{extra}]"'
        ) from exc


USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    TypeError,
    FileNotFoundError,
    FileExistsError,
    DependencyNotInstalled,
    EncoderLoadError,
)
"""What bad input raises: the CLI prints these as one line, not a traceback."""


DEBUG_ENV = "SPARK_GYM_DEBUG"
"""Set to 1 (``spark-gym --debug ...`` does) to see the traceback behind a one-line error."""


@contextmanager
def one_line_errors(command: str, also: tuple[type[BaseException], ...] = ()) -> Iterator[None]:
    """Turn :data:`USER_ERRORS` (and ``also``) into ``SystemExit("<command>: error: <message>")`` (status 1), unless
    ``SPARK_GYM_DEBUG=1`` asks for the traceback."""
    import os

    try:
        yield
    except Exception as exc:
        if not _is_user_error(exc, also) or os.environ.get(DEBUG_ENV) == "1":
            raise
        raise SystemExit(f"{command}: error: {exc}") from exc


def _is_user_error(exc: BaseException, also: tuple[type[BaseException], ...]) -> bool:
    import sys

    # An unknown env id raises gymnasium's own error type; gymnasium is looked up, never imported, here.
    gymnasium = sys.modules.get("gymnasium")
    gym_errors = (gymnasium.error.Error,) if gymnasium is not None else ()
    return isinstance(exc, USER_ERRORS + also + gym_errors)


def show_status_lines() -> None:
    """For command-line entry points: spark-gym's INFO log lines (a study's "demos ...", "wrote ...") on stderr, as
    bare messages; other libraries' INFO lines stay hidden. Library functions log; only commands call this."""
    import logging

    logging.basicConfig(format="%(message)s")
    logging.getLogger("spark_gym").setLevel(logging.INFO)


def run_command(command: Any, args: Sequence[str], prog: str, name: str, description: str | None = None) -> Any:
    """Parse ``args`` for ``command`` (a tyro ``SubcommandApp`` or one function) and run it: bad input exits with
    the one-line error ``<name>: error: ...`` (status 1, no traceback unless ``--debug``); a returned path is
    printed as ``wrote <path>``."""
    import os

    import tyro

    args = list(args)
    if "--debug" in args:
        args.remove("--debug")
        os.environ[DEBUG_ENV] = "1"
    show_status_lines()
    # A demo whose simulator fails to step or render raises RuntimeError: bad input there, a bug elsewhere.
    also = (RuntimeError,) if name.endswith(" demos") else ()
    with one_line_errors(name, also=also):
        if isinstance(command, tyro.extras.SubcommandApp):
            result = command.cli(prog=prog, description=description, args=args)
        else:
            result = tyro.cli(command, prog=prog, description=description, args=args)
    from pathlib import Path

    if isinstance(result, Path):
        print(f"wrote {result}")
    return result
