"""Grid files: the cells of a study, their kind and the values every cell shares.

```toml
kind = "closed-loop"            # what every cell runs: a key of rfwm.experiments.sweep.kinds.KINDS
study = "resilience"            # optional: post-processing after the cells finish (sweep.studies)
[study_options]                 # optional: that study's options
[fixed]                         # spec values of every cell (field names: the long flags, '_' for '-')
max_steps = 4000
[axes]                          # the grid: the cartesian product of these lists, in this order
scenario = ["E1", "E3"]
seed = [0, 1, 2]

[[blocks]]                      # optional sub-grids, each with its own folder, fixed values and axes;
folder = "e8"                   # the grid is the union of the blocks' products with the top-level axes
fixed = { scenario = "E8" }
axes = { ratio = [0.1, 0.5] }
```

A cell's directory is named after its folder and axis values (``e8/seed=0,ratio=0.1``), or by
a ``name`` template (top level or per block) formatted with the cell's values
(``name = "e8/r{ratio:g}_s{seed}"`` -> ``e8/r0.1_s0``). Two cells whose names would be equal
once cleaned (``a/b`` and ``a_b``, or names differing only in case) get ``-<hash>`` appended. A cell is identified by the SHA-256 of its kind and values
(``cell.json``): a finished cell (``metrics.json`` present, same hash) is never run again.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import tomllib

from rfwm.infra.errors import InputError

TOP_KEYS = ("kind", "study", "study_options", "name", "fixed", "axes", "blocks")
BLOCK_KEYS = ("folder", "name", "fixed", "axes")


@dataclass(frozen=True)
class Cell:
    """One run of a grid: ``values`` are the spec values as written in the grid."""

    name: str
    config: dict
    hash: str
    kind: str = "closed-loop"

    def directory(self, root: Path) -> Path:
        return Path(root) / self.name


@dataclass(frozen=True)
class Block:
    folder: str
    fixed: dict
    axes: dict
    name: str | None = None


@dataclass(frozen=True)
class Grid:
    kind: str
    fixed: dict
    axes: dict
    blocks: tuple = ()
    study: str | None = None
    study_options: dict = field(default_factory=dict)
    source: str = ""
    name: str | None = None

    def axis_names(self) -> list[str]:
        """Every axis of the grid (top-level first, then the blocks'), each once."""
        names = list(self.axes)
        for b in self.blocks or (Block("", {}, {}),):
            names += [k for k in b.axes if k not in names]
        return names

    def cells(self) -> list[Cell]:
        out = []
        for b in self.blocks or (Block("", {}, {}),):
            axes = dict(self.axes) | b.axes
            keys = list(axes)
            for values in itertools.product(*(axes[k] for k in keys)):
                config = dict(self.fixed) | b.fixed | dict(zip(keys, values))
                template = b.name or self.name
                if template is not None:
                    name = _cell_name(template, config, self.source)
                else:
                    label = ",".join(f"{k}={_slug(v)}" for k, v in zip(keys, values))
                    name = "/".join(p for p in (b.folder, label) if p) or "cell"
                out.append(Cell(name, config, config_hash(self.kind, config), self.kind))
        return unique_names(out, self.source)


def config_hash(kind: str, config: dict) -> str:
    text = json.dumps({"kind": kind, "config": config}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def unique_names(cells: list[Cell], source: str = "") -> list[Cell]:
    """``cells`` with ``-<first 8 hex digits of the hash>`` appended to every name that
    another cell shares (compared case-insensitively, as some filesystems do)."""
    seen: dict[str, list[int]] = {}
    for i, c in enumerate(cells):
        seen.setdefault(c.name.lower(), []).append(i)
    out = list(cells)
    for idx in seen.values():
        if len(idx) < 2:
            continue
        hashes = [cells[i].hash for i in idx]
        if len(set(hashes)) < len(hashes):
            raise InputError(f"{source or 'grid'}: two cells have the same values ({cells[idx[0]].name})")
        for i in idx:
            c = cells[i]
            out[i] = Cell(f"{c.name}-{c.hash[:8]}", c.config, c.hash, c.kind)
    return out


def _slug(v) -> str:
    return re.sub(r"[^A-Za-z0-9.+-]", "_", str(v))


def _cell_name(template: str, config: dict, source: str) -> str:
    """``template`` formatted with a cell's values, each path component cleaned."""
    try:
        text = template.format(**config)
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(
            f"{source}: name {template!r}: {type(exc).__name__} {exc} (placeholders are the cell's "
            f"keys: {', '.join(config)})"
        ) from None
    return _folder(text, f"{source}: name {template!r}") or "cell"


def _folder(text, where: str) -> str:
    if not isinstance(text, str):
        raise InputError(f"{where}: folder must be a string, got {text!r}")
    parts = [p for p in text.split("/") if p]
    if text.startswith("/") or any(p in (".", "..") for p in parts):
        raise InputError(f"{where}: folder must be a relative path inside the sweep directory, got {text!r}")
    return "/".join(_slug(p) for p in parts)


def _table(doc: dict, key: str, where: str) -> dict:
    value = doc.get(key, {})
    if not isinstance(value, dict):
        raise InputError(f"{where}: [{key}] must be a table, got {value!r}")
    return value


def _check_axes(axes: dict, where: str) -> None:
    for k, v in axes.items():
        if not isinstance(v, list) or not v:
            raise InputError(f"{where}: axis {k!r} must be a non-empty list, got {v!r}")
        if len(set(map(str, v))) != len(v):
            raise InputError(f"{where}: axis {k!r} repeats a value: {v!r}")


def _check_overlap(tables: list[tuple[str, dict]], where: str) -> None:
    """No key set in two of ``tables`` (named "fixed" / "axis" ...)."""
    owner: dict[str, str] = {}
    for label, table in tables:
        for k in table:
            if k in owner:
                what = "both fixed and an axis" if {owner[k], label} == {"fixed", "axis"} else "set twice"
                raise InputError(f"{where}: {k} is {what}")
            owner[k] = label


def _blocks(doc: dict, fixed: dict, axes: dict, where: str) -> tuple[Block, ...]:
    raw = doc.get("blocks", [])
    if not isinstance(raw, list) or not all(isinstance(b, dict) for b in raw):
        raise InputError(f"{where}: [[blocks]] must be an array of tables")
    blocks = []
    for i, b in enumerate(raw):
        at = f"{where}: blocks[{i}]"
        unknown = set(b) - set(BLOCK_KEYS)
        if unknown:
            raise InputError(f"{at}: unknown key(s) {', '.join(sorted(unknown))} (expected {', '.join(BLOCK_KEYS)})")
        bf, ba = _table(b, "fixed", at), _table(b, "axes", at)
        _check_axes(ba, at)
        _check_overlap([("fixed", fixed), ("axis", axes), ("fixed", bf), ("axis", ba)], at)
        name = b.get("name")
        if name is not None and not isinstance(name, str):
            raise InputError(f"{at}: name must be a string template, got {name!r}")
        blocks.append(Block(_folder(b.get("folder", ""), at), bf, ba, name))
    return tuple(blocks)


def read_grid(path: str | Path, text: str | None = None) -> Grid:
    """Parse a grid file (or ``text``, to be written to ``path``) and check its structure
    (option names are checked by :func:`load_grid`, which knows the cell kinds)."""
    p = Path(path)
    if text is None and not p.is_file():
        raise InputError(f"{p}: no such grid file")
    try:
        doc = tomllib.loads(p.read_text() if text is None else text)
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not a TOML grid file ({str(exc).splitlines()[0]})") from None
    unknown = set(doc) - set(TOP_KEYS)
    if unknown:
        raise InputError(f"{p}: unknown top-level key(s) {', '.join(sorted(unknown))} (expected {', '.join(TOP_KEYS)})")
    kind, study = doc.get("kind", "closed-loop"), doc.get("study")
    if not isinstance(kind, str) or (study is not None and not isinstance(study, str)):
        raise InputError(f"{p}: kind and study must be strings, got {kind!r}, {study!r}")
    fixed, axes = _table(doc, "fixed", str(p)), _table(doc, "axes", str(p))
    _check_axes(axes, str(p))
    _check_overlap([("fixed", fixed), ("axis", axes)], str(p))
    blocks = _blocks(doc, fixed, axes, str(p))
    if not axes and not blocks:
        raise InputError(f"{p}: expected a [fixed] table and a non-empty [axes] table (or [[blocks]])")
    name = doc.get("name")
    if name is not None and not isinstance(name, str):
        raise InputError(f"{p}: name must be a string template, got {name!r}")
    grid = Grid(kind, fixed, axes, blocks, study, _table(doc, "study_options", str(p)), str(p), name)
    grid.cells()  # name templates are checked here, with the structure
    return grid


def load_grid(path: str | Path, text: str | None = None) -> Grid:
    """:func:`read_grid`, then the kind, the study and every option name checked against the
    registries (:mod:`rfwm.experiments.sweep.kinds`, :mod:`rfwm.experiments.sweep.studies`)."""
    from rfwm.experiments.sweep.kinds import KINDS, resolve
    from rfwm.experiments.sweep.studies import STUDIES

    grid = read_grid(path, text)
    if grid.kind not in KINDS:
        raise InputError(f"{grid.source}: kind must be one of {', '.join(KINDS)}, got {grid.kind!r}")
    if grid.study is not None and grid.study not in STUDIES:
        raise InputError(f"{grid.source}: study must be one of {', '.join(STUDIES)}, got {grid.study!r}")
    if grid.study is None and grid.study_options:
        raise InputError(f"{grid.source}: [study_options] without a study")
    allowed = set(resolve(grid.kind)[0].field_names())
    used = set(grid.fixed) | set(grid.axes)
    for b in grid.blocks:
        used |= set(b.fixed) | set(b.axes)
    bad = used - allowed
    if bad:
        raise InputError(
            f"{grid.source}: unknown option(s) {', '.join(sorted(bad))} for kind {grid.kind}; "
            f"valid: {', '.join(sorted(allowed))}"
        )
    return grid


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, Path):
        return json.dumps(str(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items() if x is not None) + " }"
    raise TypeError(f"no TOML form for {v!r}")


def grid_text(doc: dict, comment: str = "") -> str:
    """A grid document (the keys of :func:`read_grid`, None values left out) as TOML text.

    Example::

        grid_text({"kind": "closed-loop", "fixed": {"max_steps": 30}, "axes": {"seed": [0, 1]}})
    """
    lines = [f"# {line}" if line else "#" for line in comment.splitlines()]
    for k in ("kind", "study", "name"):
        if doc.get(k) is not None:
            lines.append(f"{k} = {_toml_value(doc[k])}")
    for k in ("study_options", "fixed", "axes"):
        table = {a: v for a, v in (doc.get(k) or {}).items() if v is not None}
        if table or k == "fixed":
            lines += ["", f"[{k}]"] + [f"{a} = {_toml_value(v)}" for a, v in table.items()]
    for b in doc.get("blocks") or ():
        lines += ["", "[[blocks]]"] + [f"{a} = {_toml_value(v)}" for a, v in b.items() if v is not None and v != {}]
    return "\n".join(lines) + "\n"
