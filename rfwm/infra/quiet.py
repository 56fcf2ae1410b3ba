"""Silence what C extensions print straight to the process's stdout/stderr.

PyBullet prints its build banner (``pybullet build time: ...``) when imported and
``argv[0]=`` when a client connects, from C, past Python's ``sys.stdout``. Around those two
calls file descriptors 1 and 2 point at ``/dev/null``; C's own buffers are flushed before
they are restored, so nothing printed inside reaches the terminal later.

Example::

    with quiet_c_output():
        import pybullet
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C runtime to reach (not a POSIX libc)
        pass


@contextlib.contextmanager
def quiet_c_output():
    """Within the block, writes to file descriptors 1 and 2 are discarded (Python's and C's)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):
            pass
    _flush_c_stdio()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no descriptors 1/2 to redirect
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        _flush_c_stdio()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def import_pybullet():
    """``(pybullet, pybullet_utils.bullet_client)``, imported without the build banner."""
    if "pybullet" in sys.modules:
        import pybullet
        from pybullet_utils import bullet_client

        return pybullet, bullet_client
    with quiet_c_output():
        import pybullet
        from pybullet_utils import bullet_client
    return pybullet, bullet_client
