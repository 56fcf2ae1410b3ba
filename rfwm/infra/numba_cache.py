"""Where numba keeps the compiled kernels: a directory keyed by the package's sources.

numba's own cache (``cache=True``) revalidates a kernel against the modification time of
*its* file only. A kernel that calls kernels of another file (the fused persistence-image
pass calls the Rips kernel, the encoders call ``rfwm.infra.fastnn``) keeps running the callee's
old machine code after that other file changed: an edited or upgraded checkout can run
stale code. So unless the user chose ``NUMBA_CACHE_DIR`` themselves, it is set to
``$RFWM_NUMBA_CACHE_DIR`` (default ``~/.cache/rfwm-numba``) / the SHA-256 of every Python
source of ``rfwm`` and ``sim_bridge``: any source change starts a fresh, consistent cache.
The few newest directories are kept (an older checkout switched back to stays warm).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import time
from pathlib import Path

KEEP = 4  # newest cache directories kept
MIN_AGE_S = 24 * 3600  # never prune a directory used within the last day (another process)
_PACKAGES = ("rfwm", "sim_bridge")


def source_digest(root: Path) -> str:
    """SHA-256 (16 hex digits) over the paths and bytes of the packages' ``.py`` files."""
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _prune(base: Path, current: Path) -> None:
    try:
        dirs = sorted(
            (d for d in base.iterdir() if d.is_dir() and d != current), key=lambda d: d.stat().st_mtime, reverse=True
        )
    except OSError:
        return
    now = time.time()
    for d in dirs[KEEP - 1 :]:
        try:
            if now - d.stat().st_mtime > MIN_AGE_S:
                shutil.rmtree(d, ignore_errors=True)
        except OSError:
            pass


def configure() -> str | None:
    """Point numba's cache at the source-keyed directory (before any kernel is defined);
    returns it, or None when ``NUMBA_CACHE_DIR`` was already chosen by the user."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    root = Path(__file__).resolve().parents[2]
    try:
        base = Path(os.environ.get("RFWM_NUMBA_CACHE_DIR") or Path.home() / ".cache" / "rfwm-numba")
        current = base / source_digest(root)
        fresh = not current.exists()
        current.mkdir(parents=True, exist_ok=True)
        os.utime(current)
    except (OSError, RuntimeError):  # no or unwritable home: keep numba's default (next to the sources)
        return None
    if fresh:
        _prune(base, current)
    os.environ["NUMBA_CACHE_DIR"] = str(current)  # child processes share it
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba imported first: set it live
        config.CACHE_DIR = str(current)
    return str(current)
