"""The base of every experiment spec: a frozen dataclass that is the one place its
defaults are written.

A spec describes one run completely (what ``config.json`` records). Fields are declared
with :func:`param`, which carries the help text the CLI shows; the CLI builds its options
from the fields (``rfwm.cli.common.spec_option``), so a default is changed in exactly one
place.

Example::

    @dataclass(frozen=True)
    class DriveSpec(Spec):
        laps: int = param(1, "laps to drive", minimum=1)

    spec = DriveSpec.from_dict({"laps": 2}).validate()
    spec.to_dict()            # {"laps": 2}
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from rfwm.infra.errors import InputError

S = TypeVar("S", bound="Spec")


def param(
    default: Any = None,
    help: str = "",
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    choices: tuple | None = None,
    flag: str | None = None,
) -> Any:
    """A spec field: ``default``, the ``help`` text for the CLI and the bounds
    :meth:`Spec.validate` checks (``minimum``/``maximum`` inclusive, ``choices``).
    ``flag`` overrides the option name the CLI derives from the field name."""
    meta = {"help": help, "minimum": minimum, "maximum": maximum, "choices": choices, "flag": flag}
    if isinstance(default, (list, dict, set)):
        raise TypeError("spec defaults must be immutable (use a tuple)")
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class Spec:
    """Frozen, typed run description. Subclasses add fields with :func:`param` and may
    extend :meth:`validate` (call ``super().validate()`` first)."""

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def field_default(cls, name: str) -> Any:
        f = cls._field(name)
        return f.default_factory() if f.default is dataclasses.MISSING else f.default

    @classmethod
    def field_help(cls, name: str) -> str:
        return cls._field(name).metadata.get("help", "")

    @classmethod
    def _field(cls, name: str) -> dataclasses.Field:
        for f in dataclasses.fields(cls):
            if f.name == name:
                return f
        raise KeyError(f"{cls.__name__} has no field {name!r}")

    @classmethod
    def from_dict(cls: type[S], values: dict, source: str = "") -> S:
        """The spec with ``values`` over the defaults; unknown keys are refused by name.
        ``source`` (a file or grid name) prefixes error messages."""
        where = f"{source}: " if source else ""
        unknown = sorted(set(values) - set(cls.field_names()))
        if unknown:
            raise InputError(
                f"{where}unknown {cls.__name__} field(s) {', '.join(unknown)}; known: {', '.join(cls.field_names())}"
            )
        hints = typing.get_type_hints(cls)
        return cls(**{k: _coerce(v, hints[k], f"{where}{k}") for k, v in values.items()})

    def to_dict(self) -> dict:
        """JSON-ready values (paths as strings, tuples as lists)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(self)}

    def replace(self: S, **changes) -> S:
        return dataclasses.replace(self, **changes)

    def validate(self: S) -> S:
        """Check every field's bounds and choices (each item of a tuple field); returns ``self``.
        Numbers must be finite; a seed (``seed``, ``seeds``, ``*_seed``) lies in [0, 2**32 - 1]."""
        for f in dataclasses.fields(self):
            value, meta = getattr(self, f.name), f.metadata
            if value is None:
                continue
            name = meta.get("flag") or "--" + f.name.replace("_", "-")
            if meta.get("choices") is not None and value not in meta["choices"]:
                raise InputError(f"{name} must be one of {', '.join(map(str, meta['choices']))}, got {value!r}")
            lo, hi = meta.get("minimum"), meta.get("maximum")
            if f.name in ("seed", "seeds") or f.name.endswith("_seed"):
                lo, hi = max(lo or 0, 0), min(hi if hi is not None else SEED_MAX, SEED_MAX)
            for item in value if isinstance(value, tuple) else (value,):
                _check_number(name, item, lo, hi)
        return self


SEED_MAX = 2**32 - 1  # numpy's and torch's seeds are unsigned 32-bit integers


def _check_number(name: str, value, lo, hi) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        return
    if not math.isfinite(value):
        raise InputError(f"{name} must be a finite number, got {value}")
    show = (lambda v: f"{v:g}") if isinstance(value, float) else str
    if lo is not None and value < lo:
        raise InputError(f"{name} must be >= {show(lo)}, got {show(value)}")
    if hi is not None and value > hi:
        raise InputError(f"{name} must be <= {show(hi)}, got {show(value)}")


def _plain(value):
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    if isinstance(value, Spec):
        return value.to_dict()
    return value


def _coerce(value, hint, name: str):
    """``value`` (from JSON/TOML or the CLI) as the field's declared type."""
    if value is None:
        return None
    origin = typing.get_origin(hint)
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if origin in (typing.Union, types.UnionType):
        return _coerce(value, args[0], name) if len(args) == 1 else value
    try:
        if hint is Path:
            return Path(value)
        if origin is tuple:
            items = value.split(",") if isinstance(value, str) else list(value)
            kind = args[0] if args else object
            return tuple(
                _coerce(v.strip() if isinstance(v, str) else v, kind, name)
                for v in items
                if not (isinstance(v, str) and not v.strip())
            )
        if hint is bool:
            if not isinstance(value, bool):
                raise TypeError
            return value
        if hint is int:
            if isinstance(value, str):
                value = int(value)
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise TypeError
            return int(value)
        if hint is float:
            if isinstance(value, str):
                value = float(value)
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if hint is str:
            if not isinstance(value, str):
                raise TypeError
            return value
    except InputError:
        raise
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name} must be {getattr(hint, '__name__', hint)}, got {value!r}") from None
    return value
