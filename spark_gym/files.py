"""Crash-safe file publishing shared by every writer (demo files, feature cache, encoder and agent directories).

- :func:`staging_path`: a temporary sibling whose name carries the host and the writer's pid, so that
  :func:`remove_stale_staging` can tell a dead writer's leftover (kill -9) from a live writer's file.
- :func:`publish_file`: rename into place, either replacing or refusing to replace (an atomic hard link, so two
  writers racing for one name cannot silently replace each other's result).
- :func:`replace_directory`: swap a finished directory into place so that the name always holds either the old or
  the new one (Linux ``renameat2(RENAME_EXCHANGE)``; two renames elsewhere).

Standard library only: any layer may use it.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import fcntl
import glob
import hashlib
import os
import shutil
import socket
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def host_token() -> str:
    """This host and pid namespace: containers sharing a host name (``--network=host``) do not share pids."""
    host = socket.gethostname().replace(".", "-")
    try:
        return f"{host}-{os.stat('/proc/self/ns/pid').st_ino}"
    except OSError:
        return host


def staging_path(target: str | os.PathLike[str], suffix: str = ".tmp") -> Path:
    """``.<name>.<host>.<pid>.<random><suffix>`` beside ``target``."""
    target = Path(target)
    return target.with_name(f".{target.name}.{host_token()}.{os.getpid()}.{uuid.uuid4().hex[:8]}{suffix}")


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes, read in 4 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def process_alive(pid: int) -> bool:
    """Whether a process with this pid exists on this host (one we may not signal counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_staging(target: str | os.PathLike[str], suffix: str = ".tmp") -> list[Path]:
    """Delete the staging files and folders of ``target`` left by dead writers of this host; return them.

    Leftovers of other hosts (a shared folder) are kept: their writers cannot be checked from here.
    """
    target = Path(target)
    host = host_token()
    removed = []
    for stale in target.parent.glob(f"{glob.escape(f'.{target.name}.{host}.')}*{glob.escape(suffix)}"):
        pid = stale.name[len(f".{target.name}.{host}.") :].split(".", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not process_alive(int(pid)):
            if stale.is_dir():
                shutil.rmtree(stale, ignore_errors=True)
            else:
                stale.unlink(missing_ok=True)
            removed.append(stale)
    return removed


def publish_file(staging: str | os.PathLike[str], target: str | os.PathLike[str], *, replace: bool) -> Path:
    """Move a finished ``staging`` file to ``target``.

    With ``replace=False`` the move is a hard link plus unlink: it fails (``FileExistsError``) if ``target`` appeared
    meanwhile, whoever created it, and ``staging`` is then left in place for the caller to keep or drop.
    """
    staging, target = Path(staging), Path(target)
    if replace:
        os.replace(staging, target)
        return target
    try:
        os.link(staging, target)
    except FileExistsError:
        raise
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV):
            raise
        # A filesystem without hard links: an existence check, then the rename (not atomic).
        if target.exists():
            raise FileExistsError(errno.EEXIST, "exists", str(target)) from exc
        os.replace(staging, target)
        return target
    staging.unlink()
    return target


def _exchange(first: Path, second: Path) -> bool:
    """Atomically swap two paths (Linux renameat2); ``False`` where unsupported."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    libc = ctypes.CDLL(name, use_errno=True)
    rename = getattr(libc, "renameat2", None)
    if rename is None:
        return False
    done = rename(_AT_FDCWD, os.fsencode(first), _AT_FDCWD, os.fsencode(second), _RENAME_EXCHANGE)
    if done == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(code, os.strerror(code), str(second))


def replace_directory(staging: str | os.PathLike[str], target: str | os.PathLike[str]) -> Path:
    """Put the finished directory ``staging`` at ``target`` (replacing what is there) and delete the old one.

    At every moment ``target`` holds a whole directory, the old or the new: an atomic exchange where the kernel
    offers it; elsewhere two renames, where a kill between them leaves the old one under a ``.old`` staging name.
    """
    staging, target = Path(staging), Path(target)
    if not target.exists():
        try:
            os.replace(staging, target)
            return target
        except OSError as exc:  # another writer put a directory there since the check: swap with it instead
            if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
    if _exchange(staging, target):
        shutil.rmtree(staging, ignore_errors=True)  # now the old directory
        return target
    retired = staging_path(target, ".old")
    os.replace(target, retired)
    os.replace(staging, target)
    shutil.rmtree(retired, ignore_errors=True)
    return target


_HELD_LOCKS: set[int] = set()  # this process's exclusive_folder lock descriptors


def _drop_inherited_locks() -> None:
    # A flock belongs to the open file, which a forked child shares: a child outliving its parent (a DataLoader
    # worker lingers ~5 s after a kill -9 of the trainer) would hold the dead run's folder and lock out the run
    # torchrun restarts at once. Closing the child's copy leaves the parent's lock held (only LOCK_UN would not).
    for fd in _HELD_LOCKS:
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD_LOCKS.clear()


os.register_at_fork(after_in_child=_drop_inherited_locks)


@contextmanager
def exclusive_folder(folder: str | os.PathLike[str], what: str) -> Iterator[Path]:
    """Hold ``folder/.lock`` (``flock``) while the block runs, so two processes never write one folder at once. The
    kernel drops the lock when the holder exits, kill -9 included, so a dead run never blocks the next one; processes
    forked inside the block do not hold it.

    Raises:
        FileExistsError: another live process holds it (named, with ``what`` it is doing).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fd = os.open(folder / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
    _HELD_LOCKS.add(fd)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 256, 0).decode(errors="replace").strip() or "another process"
            raise FileExistsError(
                f"{str(folder)!r} is in use by {holder} ({what}); wait for it to finish or use another folder"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}".encode(), 0)
        yield folder
    finally:
        if fd in _HELD_LOCKS:  # a forked child leaving the block closed its copy already
            _HELD_LOCKS.discard(fd)
            os.close(fd)
