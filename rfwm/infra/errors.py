"""Exceptions raised by the library for bad user input, and how any exception reads to a user.

The CLI turns :class:`InputError` (and the other user errors :func:`user_message` recognises)
into a one-line message and exit status 2.
"""

from __future__ import annotations

import json
import pickle
import zipfile
import zlib

import tomllib


class InputError(ValueError):
    """Bad input (file, array or parameter). ``str(err)`` is a single line for the user."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


_FILE_LOCALS = ("file", "filename", "fname", "fid", "path", "p", "f", "ep", "src")


def _file_being_read(exc: BaseException) -> str | None:
    """The file a decode error came from: the innermost frame of its traceback with a local
    (``file``, ``path``, ...) naming an existing file; None if no frame has one."""
    from pathlib import Path

    tb, frames = exc.__traceback__, []
    while tb is not None:
        frames.append(tb.tb_frame)
        tb = tb.tb_next
    for frame in reversed(frames):
        local = frame.f_locals
        named = [local.get(n) for n in _FILE_LOCALS if isinstance(local.get(n), (str, Path))]
        for value in named + [v for v in local.values() if isinstance(v, Path)]:
            try:
                if str(value) and Path(value).is_file():
                    return str(value)
            except (OSError, ValueError):
                continue
    return None


def user_message(exc: BaseException) -> str | None:
    """One line for a user-input error, or None for a defect (a bug keeps its traceback).

    User-input errors: :class:`InputError`; an ``OSError`` (a path that cannot be read or
    written, a full disk); a decode error of a file read (malformed JSON, TOML, zip, text,
    pickle stream); running out of memory for the sizes asked for.

    Example::

        user_message(PermissionError(13, "Permission denied", "out/x.npy"))
        # 'out/x.npy: expected a path that can be read or written, got Permission denied'
    """
    if isinstance(exc, InputError):
        return _first_line(exc)
    if isinstance(exc, OSError):
        what = exc.strerror or _first_line(exc)
        if exc.filename is None:
            return f"expected a readable and writable file system, got {type(exc).__name__}: {what}"
        where = f"{exc.filename}" + (f" -> {exc.filename2}" if exc.filename2 else "")
        return f"{where}: expected a path that can be read or written, got {what}"
    decode = (
        json.JSONDecodeError,
        tomllib.TOMLDecodeError,
        zipfile.BadZipFile,
        UnicodeDecodeError,
        EOFError,
        zlib.error,
    )
    if isinstance(exc, decode) or isinstance(exc, pickle.UnpicklingError):
        where = _file_being_read(exc)
        return f"{where or 'input file'}: expected a well-formed file, got {type(exc).__name__}: {_first_line(exc)}"
    if isinstance(exc, MemoryError):
        return f"expected sizes that fit in memory, got {type(exc).__name__}: {_first_line(exc)} (use smaller sizes)"
    return None
