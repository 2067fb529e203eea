"""Run the `pipeline` CLI with a disk that fills up: `python fault_inject.py ARGS` behaves as
`python -m pipeline ARGS`, except that fsync of a file whose name contains
$PIPELINE_FAULT_ENOSPC fails with ENOSPC, as a full disk makes it fail (the write-back of the
data finds no free block). Used by tests/test_store_robustness.py where no tmpfs can be mounted."""
from __future__ import annotations

import errno
import os
import runpy
import sys

_real_fsync = os.fsync
_NAME = os.environ["PIPELINE_FAULT_ENOSPC"]


def _fsync(fd: int) -> None:
    try:
        target = os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        target = ""
    if _NAME in os.path.basename(target):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    _real_fsync(fd)


os.fsync = _fsync
sys.argv[0] = "pipeline"
runpy.run_module("pipeline", run_name="__main__", alter_sys=True)
