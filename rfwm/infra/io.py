"""Safe array loading and atomic writing.

Arrays are loaded with ``allow_pickle=False`` only; every problem is reported as an
:class:`~rfwm.infra.errors.InputError` whose message names the file and what was expected.
Writers go through a temporary file in the destination directory and ``os.replace``,
so a crash never leaves a partial output behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Iterator

import numpy as np

from rfwm.infra.errors import InputError

NPY_MAGIC = b"\x93NUMPY"
_UMASK = os.umask(0)
os.umask(_UMASK)
ZIP_MAGIC = b"PK\x03\x04"


def _check_array(arr: np.ndarray, where: str) -> np.ndarray:
    if arr.dtype.hasobject:
        raise InputError(f"{where}: expected a numeric array, got dtype {arr.dtype} (object arrays are never loaded)")
    if not (np.issubdtype(arr.dtype, np.number)) or np.issubdtype(arr.dtype, np.timedelta64):
        raise InputError(f"{where}: expected a numeric (real or complex) array, got dtype {arr.dtype}")
    if arr.size == 0:
        raise InputError(f"{where}: array is empty (shape {arr.shape})")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        first = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        raise InputError(f"{where}: contains {bad} NaN/Inf value(s), first at index {first}")
    return arr


def load_array(path: str | os.PathLike, key: str | None = None, default_keys: tuple[str, ...] = ("csi",)) -> np.ndarray:
    """Load a finite, non-empty numeric array from ``.npy`` or ``.npz`` (never pickles).

    For ``.npz`` files ``key`` selects the member; without it the first of ``default_keys``
    present is used, or the only member if there is exactly one.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if not p.is_file():
        raise InputError(f"{p}: not a regular file")
    with open(p, "rb") as fh:
        head = fh.read(6)
    try:
        if head == NPY_MAGIC:
            arr = np.load(p, allow_pickle=False)
            where = str(p)
        elif head[:4] == ZIP_MAGIC:
            with np.load(p, allow_pickle=False) as npz:
                names = list(npz.files)
                if key is None:
                    key = next((k for k in default_keys if k in names), names[0] if len(names) == 1 else None)
                if key is None or key not in names:
                    want = key if key is not None else " or ".join(default_keys)
                    raise InputError(f"{p}: expected an array named {want!r} in the .npz, found {names}")
                arr = npz[key]
                where = f"{p}[{key}]"
        else:
            raise InputError(f"{p}: not a .npy or .npz file (bad magic bytes {head!r})")
    except InputError:
        raise
    except ValueError as exc:  # pickled/object arrays and malformed headers
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "pickle" in msg.lower():
            raise InputError(f"{p}: holds a pickled/object array, which is never loaded") from None
        raise InputError(f"{p}: corrupt array file ({msg})") from None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise InputError(
            f"{p}: corrupt array file ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from None
    return _check_array(np.asarray(arr), where)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(dest: Path) -> None:
    """Remove the temporary siblings of ``dest`` (``.<name>.<pid>.*.tmp*``) left by a writer
    that was killed (its process no longer exists); those of live writers are kept."""
    pattern = re.compile(re.escape(f".{dest.name}.") + r"(\d+)\..*\.tmp")
    with contextlib.suppress(OSError):
        for entry in dest.parent.iterdir():
            m = pattern.fullmatch(entry.name) or pattern.match(entry.name)
            if m and not _pid_alive(int(m.group(1))):
                with contextlib.suppress(OSError):
                    shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    On any exception the temporary file is removed and ``path`` is left untouched. The
    temporary name carries the writer's pid, so one left by a killed writer is removed by
    the next write of ``path``.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(dest)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.{os.getpid()}.", suffix=".tmp" + dest.suffix, dir=dest.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_UMASK)  # mkstemp creates 0600; outputs get the usual mode
        os.replace(tmp_path, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def save_npy(path: str | os.PathLike, arr: np.ndarray) -> None:
    """Write one array as ``.npy`` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, arr, allow_pickle=False)


def save_npz(path: str | os.PathLike, compressed: bool = True, **arrays: np.ndarray) -> None:
    """Write named arrays as ``.npz`` atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            (np.savez_compressed if compressed else np.savez)(fh, **arrays)


def cache_root() -> Path:
    """Where rfwm caches expensive artifacts: ``$RFWM_CACHE_DIR`` or ``~/.cache/rfwm``."""
    return Path(os.environ.get("RFWM_CACHE_DIR", Path.home() / ".cache" / "rfwm"))


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes (identifies the exact checkpoint a result came from)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented JSON atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n")


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def save_figure(fig, path: str | os.PathLike, dpi: int = 120) -> None:
    """Save a matplotlib figure atomically (format from the destination suffix)."""
    dest = Path(path)
    with atomic_path(dest) as tmp:
        fig.savefig(tmp, dpi=dpi, format=dest.suffix.lstrip(".") or "png", bbox_inches="tight")


def load_json(path: str | os.PathLike, what: str = "JSON file", kind: type = dict):
    """The JSON value of ``path``, which must be a ``kind`` (``dict`` or ``list``); a missing,
    unreadable or malformed file is an :class:`InputError` naming it.

    Example::

        index = load_json(Path("data/index.json"), "episode index")     # {"0": {...}, ...}
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"{p}: expected a {what}, got no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: expected a readable {what}, got {type(exc).__name__}: {exc}") from None
    try:
        obj = json.loads(text)
    except ValueError as exc:
        raise InputError(f"{p}: expected a {what} (JSON), got malformed JSON ({str(exc).splitlines()[0]})") from None
    if not isinstance(obj, kind):
        raise InputError(f"{p}: expected a {what} holding a JSON {_json_kind(kind)}, got {_json_kind(type(obj))}")
    return obj


def _json_kind(kind: type) -> str:
    return {dict: "object", list: "array", str: "string", int: "number", float: "number", bool: "boolean"}.get(
        kind, "null" if kind is type(None) else kind.__name__
    )


def check_writable(path: str | os.PathLike, directory: bool = False) -> None:
    """Refuse, before any work, an output that cannot be written: a file output that is a
    folder, a folder output that is a file, a parent that is a file, or a folder this process
    may not create files in (checked by creating and removing a probe file). Creates nothing.

    Example::

        check_writable(Path("out/spec.npy"))            # InputError if out is a file
        check_writable(Path("runs/e1"), directory=True)
    """
    p = Path(path)
    if p.exists() or p.is_symlink():
        if directory and not p.is_dir():
            raise InputError(f"{p}: expected a folder to write into, got an existing file")
        if not directory and p.is_dir():
            raise InputError(f"{p}: expected a file path to write, got an existing folder")
    base = p if directory and p.is_dir() else p.parent
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise InputError(f"{p}: expected a path under a folder, got {base} which is a file")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".rfwm-probe.{os.getpid()}.", suffix=".tmp", dir=base)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InputError(f"{p}: expected a writable folder, got {base} ({exc.strerror or exc})") from None


def available_memory() -> int:
    """Bytes of memory available to a new allocation (``MemAvailable`` of /proc/meminfo; a
    large number where that is unknown)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 1 << 62


def check_memory(nbytes: float, what: str, options: str) -> None:
    """Refuse, before any work, sizes whose ``what`` needs more than the memory available.

    Example::

        check_memory(1e9 * 384 * 8, "CSI series", "--steps")
        # InputError: --steps: expected sizes whose CSI series fits in the 11.2 GiB available, got 2861 GiB
    """
    avail = available_memory()
    if nbytes > avail:
        raise InputError(
            f"{options}: expected sizes whose {what} fits in the {avail / 2**30:.1f} GiB available, "
            f"got {nbytes / 2**30:.3g} GiB"
        )


def check_finite(arr: np.ndarray, what: str, cause: str) -> np.ndarray:
    """Refuse a computed ``arr`` holding NaN/Inf (``cause``: the input or option to blame)."""
    arr = np.asarray(arr)
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise InputError(f"{cause}: expected values giving a finite {what}, got {bad} NaN/Inf value(s) in it")
    return arr
