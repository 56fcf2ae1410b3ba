"""Byte-level helpers shared by the binary readers: reading a file, and the one-line
errors that name the file and the byte offset where a capture is truncated or corrupt.

The readers walk a file's record framing here before handing it to csiread, whose C
parsers stop silently at a short record and read fixed-size buffers: a capture that does
not frame cleanly is refused with its offset instead.

Example::

    data = read_bytes(path)
    need(path, data, pos, 25, "Atheros record header")    # InputError if fewer than 25 bytes at pos
"""

from __future__ import annotations

from pathlib import Path

from rfwm.infra.errors import InputError


def read_bytes(path: Path) -> bytes:
    """The whole file; InputError if it is missing, not a file or empty."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a regular file")
    data = path.read_bytes()
    if not data:
        raise InputError(f"{path}: file is empty")
    return data


def truncated(path: Path, offset: int, what: str, needed: int, left: int) -> InputError:
    """The error for a record cut short: ``FILE: truncated at byte N: ...``."""
    return InputError(f"{path}: truncated at byte {offset}: {what} needs {needed} bytes, {left} left")


def corrupt(path: Path, offset: int, what: str) -> InputError:
    """The error for a malformed record: ``FILE: corrupt at byte N: ...``."""
    return InputError(f"{path}: corrupt at byte {offset}: {what}")


def need(path: Path, data: bytes, offset: int, size: int, what: str) -> None:
    """Raise :func:`truncated` unless ``size`` bytes are left at ``offset``."""
    left = len(data) - offset
    if left < size:
        raise truncated(path, offset, what, size, left)


def parser_failed(path: Path, tool: str, exc: Exception) -> InputError:
    """The error for csiread refusing a file the framing walk accepted."""
    msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return InputError(f"{path}: csiread could not parse this {tool} capture ({msg})")
