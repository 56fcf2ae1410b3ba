"""Grid files: the axes of a study and the options every cell shares.

```toml
kind = "closed-loop"            # every cell is one `rfwm closed-loop` run (or "train-wjepa")
[fixed]                         # options of every cell (closed-loop option names, '_' for '-')
max_steps = 4000
[axes]                          # the grid: the cartesian product of these lists, in this order
scenario = ["E1", "E3"]
controller = ["proposed", "always"]
seed = [0, 1, 2]
```

A cell's directory is named after its axis values (``scenario=E1,controller=proposed,seed=0``)
and identified by the SHA-256 of its resolved options (``cell.json``): a finished cell
(``metrics.json`` present, same hash) is never run again.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

from rfwm.infra.errors import InputError



@dataclass(frozen=True)
class Cell:
    name: str
    config: dict
    hash: str

    def directory(self, root: Path) -> Path:
        return Path(root) / self.name


@dataclass(frozen=True)
class Grid:
    kind: str
    fixed: dict
    axes: dict

    def cells(self) -> list[Cell]:
        keys = list(self.axes)
        out = []
        for values in itertools.product(*(self.axes[k] for k in keys)):
            config = dict(self.fixed) | dict(zip(keys, values))
            name = ",".join(f"{k}={_slug(v)}" for k, v in zip(keys, values)) or "cell"
            out.append(Cell(name, config, config_hash(self.kind, config)))
        return out


def config_hash(kind: str, config: dict) -> str:
    text = json.dumps({"kind": kind, "config": config}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _slug(v) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]", "_", str(v))


def load_grid(path: str | Path, kinds: dict[str, set[str]]) -> Grid:
    """Parse and validate a grid file; ``kinds`` maps each cell kind to the option names
    its cells take."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such grid file")
    try:
        doc = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not a TOML grid file ({str(exc).splitlines()[0]})") from None
    unknown_top = set(doc) - {"kind", "fixed", "axes"}
    if unknown_top:
        raise InputError(f"{p}: unknown top-level key(s) {', '.join(sorted(unknown_top))} (expected kind, fixed, axes)")
    kind = doc.get("kind", "closed-loop")
    if kind not in kinds:
        raise InputError(f"{p}: kind must be one of {', '.join(kinds)}, got {kind!r}")
    allowed_options = kinds[kind]
    fixed, axes = doc.get("fixed", {}), doc.get("axes", {})
    if not isinstance(fixed, dict) or not isinstance(axes, dict) or not axes:
        raise InputError(f"{p}: expected a [fixed] table and a non-empty [axes] table")
    for k, v in axes.items():
        if not isinstance(v, list) or not v:
            raise InputError(f"{p}: axis {k!r} must be a non-empty list, got {v!r}")
        if len(set(map(str, v))) != len(v):
            raise InputError(f"{p}: axis {k!r} repeats a value: {v!r}")
    both = set(fixed) & set(axes)
    if both:
        raise InputError(f"{p}: {', '.join(sorted(both))} is both fixed and an axis")
    bad = (set(fixed) | set(axes)) - allowed_options
    if bad:
        raise InputError(f"{p}: unknown option(s) {', '.join(sorted(bad))}; valid: {', '.join(sorted(allowed_options))}")
    return Grid(kind, fixed, axes)
