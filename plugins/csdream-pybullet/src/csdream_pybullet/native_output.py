"""Keep PyBullet's C-level prints off standard output.

Connecting a PyBullet client prints ``argv[0]=`` (and, the first time, its build time) with C
``printf`` on file descriptor 1, which would corrupt machine-readable output such as
``csdream ... --json``. :func:`native_stdout_silenced` points descriptor 1 at ``/dev/null`` for
the duration of a block and flushes C's buffers before restoring it.
"""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager, suppress


def _flush_c_streams() -> None:
    with suppress(OSError, AttributeError, TypeError):  # no C library to reach (not Linux/macOS)
        ctypes.CDLL(None).fflush(None)


@contextmanager
def native_stdout_silenced() -> Iterator[None]:
    """Discard what native code writes to file descriptor 1 while the block runs."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):  # no usable descriptor 1: nothing to protect
        yield
        return
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), 1)
            try:
                yield
            finally:
                _flush_c_streams()
                os.dup2(saved, 1)
    finally:
        os.close(saved)
