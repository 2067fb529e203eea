"""Small filesystem helpers: atomic writes, durable renames, tree removal."""
from __future__ import annotations

import errno
import json
import os
import shutil
import stat
import uuid
from pathlib import Path
from typing import Any


def fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path: Path, text: str) -> None:
    """Write via a unique temp file + rename, so readers see the old or the new file, never half.
    On failure (disk full, ...) the temp file is removed and the OSError names `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if e.filename is None:  # a failed write or fsync names no file
            raise OSError(e.errno, e.strerror, str(path)) from None
        raise


def write_json(path: Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=True) + "\n")


def read_json(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8"))


def rmtree(path: Path) -> None:
    """Remove a tree, including read-only files (committed files are made read-only)."""
    def onerror(func, p, _exc):  # noqa: ANN001
        os.chmod(p, stat.S_IWUSR | stat.S_IRUSR | stat.S_IXUSR)
        func(p)

    if path.is_symlink() or path.is_file():
        path.unlink(missing_ok=True)
    elif path.exists():
        # Make dirs writable first: removing entries needs write permission on the directory.
        shutil.rmtree(path, onerror=onerror)


def os_error_hint(e: OSError, where: object = None) -> str:
    """What to do about an OS error, in one line. The error's own message names its file; where
    it names none (a failed write), `where` says whose disk it is."""
    on = f" (under {where})" if where is not None and not e.filename else ""
    if e.errno == errno.EROFS:
        return (f"the file system is read-only{on}: use a writable store (--store DIR or "
                f"$PIPELINE_STORE); a run whose stages are all cached needs no writes")
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        return (f"the disk is full{on}: free space (`pipeline gc --older-than 0s` drops what no "
                f"ref reaches) or use a store on a larger disk (--store DIR); nothing committed "
                f"was lost, rerun to continue")
    if e.errno in (errno.EACCES, errno.EPERM):
        return (f"permission denied{on}: check the owner and mode of the file and its directory, "
                f"or use a store you can write to (--store DIR)")
    return f"check the file and the disk it is on{on}, then rerun (nothing committed was lost)"
