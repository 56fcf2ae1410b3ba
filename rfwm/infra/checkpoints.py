"""Torch checkpoints: written atomically, read with ``weights_only=True`` and validated.

Every checkpoint is a dict whose ``format`` names its kind and schema version
(``rfwm-cjepa/1``, ``rfwm-dqn/1``, ...). :func:`load_checkpoint` refuses a file that is not
such a dict, has another format, lacks a key the reader asks for, or holds NaN/Inf weights;
:func:`checkpoint_errors` turns what goes wrong while a model is built from it (a missing
key, a config field it does not know, a tensor of the wrong shape) into an
:class:`~rfwm.infra.errors.InputError` naming the file.

Example::

    st = load_checkpoint("models/dqn_e1.pt", "rfwm-dqn/1", keys=("config", "q"))
    with checkpoint_errors("models/dqn_e1.pt", "rfwm-dqn/1"):
        q = QNetwork(DQNConfig(**st["config"]))
        q.load_state_dict(st["q"])
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Iterator

import torch

from rfwm.infra.errors import InputError
from rfwm.infra.io import atomic_path


def save_checkpoint(path: str | Path, obj: dict) -> None:
    """torch.save through a temporary file and rename (never a partial checkpoint)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.getvalue())


class Checkpoint(dict):
    """A loaded checkpoint: a missing key is an InputError naming the file."""

    path: Path = Path()
    fmt: str = ""

    def __missing__(self, key):
        raise InputError(
            f"{self.path}: expected a {self.fmt} checkpoint with {key!r}, got keys {sorted(map(str, self))}"
        )


def _non_finite(obj, where: str = "") -> str | None:
    """The first entry (``model.encoder.weight``) of ``obj`` holding NaN/Inf, or None."""
    if isinstance(obj, torch.Tensor):
        if obj.is_floating_point() or obj.is_complex():
            return None if bool(torch.isfinite(obj).all()) else where or "tensor"
        return None
    if isinstance(obj, dict):
        items = obj.items()
    elif isinstance(obj, (list, tuple)):
        items = enumerate(obj)
    else:
        if isinstance(obj, float) and obj != obj:  # NaN setting
            return where
        return None
    for k, v in items:
        bad = _non_finite(v, f"{where}.{k}" if where else str(k))
        if bad is not None:
            return bad
    return None


def load_checkpoint(path: str | Path, fmt: str, keys: tuple[str, ...] = ()) -> Checkpoint:
    """A checkpoint dict whose ``format`` is ``fmt`` and holds ``keys``, every weight finite;
    every problem is a one-line InputError naming the file."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: expected a {fmt} checkpoint, got no such checkpoint file")
    if not p.is_file():
        raise InputError(f"{p}: expected a {fmt} checkpoint file, got a folder")
    try:
        st = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise InputError(f"{p}: expected a {fmt} checkpoint, got an unreadable file ({type(exc).__name__})") from None
    if not isinstance(st, dict) or st.get("format") != fmt:
        got = st.get("format") if isinstance(st, dict) else type(st).__name__
        raise InputError(f"{p}: expected a {fmt} checkpoint, got {got!r}")
    missing = [k for k in keys if k not in st]
    if missing:
        raise InputError(f"{p}: expected a {fmt} checkpoint with {', '.join(missing)}, got keys {sorted(st)}")
    bad = _non_finite({k: v for k, v in st.items() if k not in ("meta", "extra")})
    if bad is not None:
        raise InputError(f"{p}: expected finite weights, got NaN/Inf in {bad}")
    ck = Checkpoint(st)
    ck.path, ck.fmt = p, fmt
    return ck


@contextlib.contextmanager
def checkpoint_errors(path: str | Path, fmt: str) -> Iterator[None]:
    """Building a model from checkpoint ``path``: a missing key, an unknown config field or a
    tensor of the wrong shape is an InputError naming the file."""
    try:
        yield
    except InputError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError, IndexError) as exc:
        text = str(exc).strip().splitlines()
        raise InputError(
            f"{path}: expected a {fmt} checkpoint this version can load, got {type(exc).__name__}: "
            f"{text[0][:200] if text else ''}"
        ) from None
