"""Durable atomic file writes: a crash or power loss mid-write leaves the old file (or none),
never half a new one, and a file whose rename returned is on disk.

``atomic_path`` writes into a temporary file beside the target, ``fsync``s it, renames it over
the target and ``fsync``s the folder, so the rename itself survives a power loss. The
temporary files are named ``.<name>.<random><suffix>``: :func:`remove_temporaries` clears the
ones a killed process left behind.

Fault injection, for testing that a run killed at any point of a write sequence resumes (the
checkpoints'): with the environment variable ``TORCHRL_EXPLORE_KILL_AT_WRITE=N`` the process
kills itself (SIGKILL) at its N-th crash point (:func:`crash_point`): a write with
``crash_points=True`` has one after its temporary file is written and one after its rename.
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
from pathlib import Path

KILL_AT_WRITE = "TORCHRL_EXPLORE_KILL_AT_WRITE"
_crash_points = 0


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, crash_points: bool = False):
    """Yield a temporary path beside ``path``; on success it is synced and renamed over ``path``.

    With ``crash_points`` the write counts two :func:`crash_point` s (before and after the rename).

    Example::

        with atomic_path("run/policy.pt") as tmp:
            torch.save(state, tmp)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix or ".tmp")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it 0600; the result should be an ordinary file
    try:
        yield Path(tmp)
        _fsync(tmp)
        if crash_points:
            crash_point()
        os.replace(tmp, path)
        sync_folder(path.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    if crash_points:
        crash_point()


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically and durably."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def sync_folder(folder: str | os.PathLike) -> None:
    """``fsync`` a folder, so that the names created, renamed or removed in it are on disk."""
    fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def remove_temporaries(folder: str | os.PathLike, name_glob: str = "*") -> list[Path]:
    """Delete the temporary files :func:`atomic_path` left in ``folder`` for targets matching
    ``name_glob`` (a process killed mid-write leaves them); returns what was removed."""
    removed = sorted(Path(folder).glob(f".{name_glob}.*"))
    for path in removed:
        path.unlink(missing_ok=True)
    return removed


def crash_point() -> None:
    """Count one point of a write sequence at which a crash must be survivable; the N-th, with
    ``TORCHRL_EXPLORE_KILL_AT_WRITE=N``, kills this process (a test's stand-in for a crash)."""
    global _crash_points
    _crash_points += 1
    if os.environ.get(KILL_AT_WRITE) == str(_crash_points):
        os.kill(os.getpid(), signal.SIGKILL)


def crash_points_passed() -> int:
    """How many crash points this process has passed (a test counts a run's with it)."""
    return _crash_points


def _fsync(path: str | os.PathLike) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
