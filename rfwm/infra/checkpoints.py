"""Torch checkpoints: written atomically, read with ``weights_only=True`` and a format check."""

from __future__ import annotations

import io
from pathlib import Path

import torch

from rfwm.infra.errors import InputError
from rfwm.infra.io import atomic_path


def save_checkpoint(path: str | Path, obj: dict) -> None:
    """torch.save through a temporary file and rename (never a partial checkpoint)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


def load_checkpoint(path: str | Path, fmt: str) -> dict:
    """A checkpoint dict whose ``format`` is ``fmt``; every problem is a one-line InputError."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such checkpoint")
    try:
        st = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise InputError(f"{p}: not a readable torch checkpoint ({type(exc).__name__})") from None
    if not isinstance(st, dict) or st.get("format") != fmt:
        raise InputError(f"{p}: expected a {fmt} checkpoint")
    return st
