"""One writer per recipe key: O_EXCL lock files that expire when their owner dies.

A lock file holds {"pid", "host", "started", "proc_start"}. On the same host a lock is dead
when its pid no longer runs, or runs but started at another time (the pid was reused). Locks of
another host cannot be probed; they are honoured until `gc` removes them past its cutoff.
"""
from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .fsutil import read_json

HOST = socket.gethostname()
_UNWRITTEN_GRACE_S = 10.0  # an empty lock file younger than this is being written right now


def process_start(pid: int) -> float | None:
    import psutil

    try:
        return psutil.Process(pid).create_time()
    except (psutil.NoSuchProcess, psutil.AccessDenied, ProcessLookupError):
        return None


def identity() -> dict[str, Any]:
    """The owner record of this process (lock files, staging dirs)."""
    return {"pid": os.getpid(), "host": HOST, "started": time.time(),
            "proc_start": process_start(os.getpid())}


def owner_alive(info: dict[str, Any] | None) -> bool:
    """Whether the process that wrote `info` may still be running."""
    if not info:
        return False
    if info.get("host") != HOST:
        return True
    pid = info.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, owned by someone else
    start = process_start(pid)
    recorded = info.get("proc_start")
    if start is not None and isinstance(recorded, (int, float)) and abs(start - recorded) > 1.0:
        return False  # the pid was reused by another process
    return True


def read_lock(path: Path) -> dict[str, Any] | None:
    """The lock's owner record; None if absent; {} if unreadable (being written, or garbage)."""
    try:
        info = read_json(path)
        return info if isinstance(info, dict) else {}
    except FileNotFoundError:
        return None
    except (ValueError, OSError):
        return {}


def lock_is_stale(path: Path, info: dict[str, Any] | None) -> bool:
    if info is None:
        return False
    if info == {}:
        try:
            return time.time() - path.stat().st_mtime > _UNWRITTEN_GRACE_S
        except FileNotFoundError:
            return False
    return not owner_alive(info)


class Lock:
    """Exclusive lock on one recipe key. Use as a context manager."""

    def __init__(self, path: Path, poll_s: float = 0.05) -> None:
        self.path = path
        self.poll_s = poll_s
        self.held = False

    def try_acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            self._break_if_stale()
            return False
        with os.fdopen(fd, "w") as f:
            json.dump(identity(), f)
            f.flush()
            os.fsync(f.fileno())
        self.held = True
        return True

    def _break_if_stale(self) -> None:
        # The re-read and unlink happen under a directory-wide flock, so two processes that both
        # saw the same dead lock cannot end up removing each other's fresh lock.
        if not lock_is_stale(self.path, read_lock(self.path)):
            return
        with open(self.path.parent / ".guard", "a") as guard:
            fcntl.flock(guard, fcntl.LOCK_EX)
            try:
                if lock_is_stale(self.path, read_lock(self.path)):
                    self.path.unlink(missing_ok=True)
            finally:
                fcntl.flock(guard, fcntl.LOCK_UN)

    def acquire(self, on_wait: Callable[[dict[str, Any]], None] | None = None) -> None:
        """Block until held. `on_wait(owner)` is called once if another process holds it."""
        told = False
        while not self.try_acquire():
            if not told and on_wait is not None:
                # Tell only about a holder we can name: right after a dead lock was broken (or
                # while a new one is being written) the file is absent or still empty.
                owner = read_lock(self.path)
                if owner and owner.get("pid") is not None:
                    on_wait(owner)
                    told = True
            time.sleep(self.poll_s)

    def release(self) -> None:
        if self.held:
            self.path.unlink(missing_ok=True)
            self.held = False

    def __enter__(self) -> Lock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
