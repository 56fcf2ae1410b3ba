"""What a sweep hands its study and writes beside its cells: finished cells and CSV tables."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rfwm.infra.io import atomic_path


@dataclass(frozen=True)
class CellResult:
    """A finished cell: its name, validated spec, directory and metrics."""

    name: str
    spec: Any
    directory: Path
    metrics: dict


def write_rows_csv(path: Path, rows: list[dict], keys: list[str] | None = None) -> None:
    """``rows`` as CSV (columns: ``keys`` or the first row's), None as empty, commas as ';'.

    Example::

        write_rows_csv(Path("t.csv"), [{"seed": 0, "reward": 1.5}])     # seed,reward / 0,1.5
    """
    keys = keys or list(rows[0])
    with atomic_path(path) as tmp:
        tmp.write_text(
            ",".join(keys)
            + "\n"
            + "\n".join(",".join("" if r.get(k) is None else str(r[k]).replace(",", ";") for k in keys) for r in rows)
            + "\n"
        )


def write_cells_csv(path: Path, cells: list, status: dict, axes: list[str]) -> None:
    """One row per cell (:class:`~rfwm.experiments.sweep.grid.Cell`): its axis values, its
    state and the scalar metrics of its run (``status``: name -> CellStatus)."""
    rows, keys = [], []
    for c in cells:
        st = status[c.name]
        scalars = {k: v for k, v in (st.metrics or {}).items() if isinstance(v, (int, float, str, bool)) or v is None}
        keys += [k for k in scalars if k not in keys and k not in axes]
        rows.append(scalars | {a: c.config.get(a) for a in axes} | {"state": st.state})
    write_rows_csv(path, rows, axes + ["state"] + keys)
