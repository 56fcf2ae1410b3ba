"""Channel atlas: Sionna RT paths solved once on a grid over the road band, queried per pose.

A query takes the nearest grid node's paths and corrects each path's delay, phase and
spreading gain for the displacement from the node (image-source model; see
:func:`rfwm.sim_bridge.radio._atlas_kernels.corrected_csi`). Plain complex interpolation of CSI
between nodes would be wrong: at 2.14 GHz the wavelength (14 cm) is comparable to the grid
spacing, so neighbouring nodes' CSI phases are unrelated. In a cell across which a strong path
appears or vanishes, the path's validity boundary is located by bisection at build time and the
query keeps each path only on its side of that line
(:mod:`rfwm.sim_bridge.radio._atlas_boundaries`).

Atlases are cached on disk under ``cache_dir()`` keyed by a SHA-256 over scene, radio
config, solver settings, grid settings, the Sionna RT version and the atlas format.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from numba import njit

from rfwm.infra.errors import InputError
from rfwm.infra.io import cache_root, save_json, save_npz
from rfwm.sim_bridge.radio import _atlas_boundaries as boundaries
from rfwm.sim_bridge.radio._atlas_kernels import atlas_csi_batch
from rfwm.sim_bridge.radio.config import RadioConfig, SolverConfig
from rfwm.sim_bridge.scene.description import SceneDescription

ATLAS_FORMAT = "rfwm-atlas/3"  # 2: every path found, bit-reproducible; 3: path-set boundary cells
BOUNDARY_TABLES = ("node_map", "cell_map", "cell_ptr", "e_site", "e_idx", "e_line")


@dataclass(frozen=True)
class GridConfig:
    """Square grid of ``spacing`` [m] covering every point within ``band_half_width`` [m] of
    the road centre line (beyond the 0.5 m off-road limit, so a terminating robot still
    gets CSI)."""

    spacing: float = 0.15
    band_half_width: float = 0.65

    def __post_init__(self):
        if not 0.01 <= self.spacing <= 2.0:
            raise InputError(f"atlas grid spacing must be between 0.01 and 2 m, got {self.spacing}")
        if not 0.0 < self.band_half_width <= 5.0:
            raise InputError(f"atlas band half-width must be in (0, 5] m, got {self.band_half_width}")


def cache_dir() -> Path:
    """``$RFWM_CACHE_DIR`` or ``~/.cache/rfwm``, with ``atlas/`` below it."""
    return cache_root() / "atlas"


def sionna_version() -> str:
    from importlib.metadata import version

    return version("sionna-rt")


def atlas_key(scene: SceneDescription, radio: RadioConfig, solver: SolverConfig, grid: GridConfig) -> str:
    payload = {
        "format": ATLAS_FORMAT,
        "scene": scene.hash(),
        "radio": dataclasses.asdict(radio),
        "solver": dataclasses.asdict(solver),
        "grid": dataclasses.asdict(grid),
        "boundaries": boundary_settings(),
        "sionna_rt": sionna_version(),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()


def boundary_settings() -> dict:
    """The path-set boundary settings an atlas is built with (part of its cache key)."""
    return {
        "power_db": boundaries.BOUNDARY_POWER_DB,
        "bisection_steps": boundaries.BISECTION_STEPS,
        "source_tol_m": boundaries.SOURCE_TOL_M,
        "max_spacing_m": boundaries.BOUNDARY_MAX_SPACING_M,
        "path_identity": "interaction types, objects, faces; image source",
    }


def grid_nodes(scene: SceneDescription, grid: GridConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grid origin ``(2,)``, shape ``(nx, ny)`` and node cell indices ``(G, 2)`` int of the
    cells whose centres lie within the band (plus one spacing, so nearest nodes cover it)."""
    road = scene.road
    lo = road.points.min(axis=0) - grid.band_half_width - grid.spacing
    hi = road.points.max(axis=0) + grid.band_half_width + grid.spacing
    shape = np.ceil((hi - lo) / grid.spacing).astype(int) + 1
    ij = np.stack(np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij"), axis=-1).reshape(-1, 2)
    xy = lo + ij * grid.spacing
    _, lateral = road.project(xy)
    keep = np.abs(lateral) <= grid.band_half_width + grid.spacing
    return lo, shape, ij[keep]


def _compact(a: np.ndarray, tau: np.ndarray, doa: np.ndarray, valid: np.ndarray, sig: np.ndarray):
    """Move valid paths to the front of the path axis; returns arrays trimmed to the max count."""
    order = np.argsort(~valid, axis=-1, kind="stable")  # (G, S, P)
    n_valid = valid.sum(axis=-1).astype(np.int32)
    p = max(int(n_valid.max()), 1)
    order = order[..., :p]
    a = np.take_along_axis(a, order[:, :, None, :], axis=-1)
    tau = np.take_along_axis(tau, order, axis=-1)
    doa = np.take_along_axis(doa, order[..., None], axis=-2)
    sig = np.take_along_axis(sig, order, axis=-1)
    return a, tau, doa, n_valid, sig


def no_boundaries(shape, node_ij) -> dict:
    """Boundary tables with no boundary cell (every query takes its nearest node)."""
    node_map = -np.ones(tuple(int(v) for v in shape), dtype=np.int32)
    node_map[node_ij[:, 0], node_ij[:, 1]] = np.arange(len(node_ij))
    return {
        "node_map": node_map,
        "cell_map": -np.ones_like(node_map),
        "cell_ptr": np.zeros(1, dtype=np.int32),
        "e_site": np.zeros(0, dtype=np.int32),
        "e_idx": np.zeros((0, 4), dtype=np.int32),
        "e_line": np.zeros((0, 3)),
    }


class ChannelAtlas:
    """Per-node paths on a grid; ``csi(xy)`` gives CSI ``(S, M, K)`` complex64 at a position.

    ``boundary`` holds the path-set boundary cells (:data:`BOUNDARY_TABLES`, see
    :func:`rfwm.sim_bridge.radio._atlas_boundaries.cell_entries`); None: none."""

    def __init__(self, *, meta: dict, origin, shape, node_ij, node_pos, a, tau, doa, n_valid, boundary=None):
        self.meta = meta
        self.origin = np.asarray(origin, dtype=np.float64)
        self.shape = tuple(int(v) for v in shape)
        self.node_ij = np.asarray(node_ij, dtype=np.int32)
        self.node_pos = np.ascontiguousarray(node_pos, dtype=np.float64)
        self.a = np.ascontiguousarray(a, dtype=np.complex64)
        self.tau = np.ascontiguousarray(tau, dtype=np.float64)
        self.doa = np.ascontiguousarray(doa, dtype=np.float32)
        self.n_valid = np.ascontiguousarray(n_valid, dtype=np.int32)
        self.spacing = float(meta["grid"]["spacing"])
        self.antenna_height = float(meta["antenna_height"])
        radio = meta["radio"]
        offsets = RadioConfig(**radio).subcarrier_offsets_hz()
        self.f0 = float(radio["carrier_hz"] + offsets[0])
        self.df = float(offsets[1] - offsets[0]) if len(offsets) > 1 else 0.0
        self.n_subcarriers = len(offsets)
        self._lookup = self._nearest_lookup()
        tables = no_boundaries(self.shape, self.node_ij) if boundary is None else boundary
        self.boundary = {k: np.ascontiguousarray(tables[k]) for k in BOUNDARY_TABLES}
        for k in ("node_map", "cell_map", "cell_ptr", "e_site", "e_idx"):
            self.boundary[k] = self.boundary[k].astype(np.int32)
        self.boundary["e_line"] = self.boundary["e_line"].astype(np.float64)

    @property
    def n_boundary_cells(self) -> int:
        return len(self.boundary["cell_ptr"]) - 1

    def without_boundaries(self) -> "ChannelAtlas":
        """The same nodes with no boundary cell: every query moves its nearest node's paths."""
        fields = ("origin", "shape", "node_ij", "node_pos", "a", "tau", "doa", "n_valid")
        return ChannelAtlas(meta=self.meta, **{k: getattr(self, k) for k in fields})

    @property
    def n_nodes(self) -> int:
        return len(self.node_pos)

    @property
    def csi_shape(self) -> tuple[int, int, int]:
        return self.a.shape[1], self.a.shape[2], self.n_subcarriers

    def _nearest_lookup(self) -> np.ndarray:
        """Dense ``(nx, ny)`` map from every grid cell to its nearest node (cells outside the
        band map to the nearest band node, so every position gets a node)."""
        from scipy.spatial import cKDTree

        ij = np.stack(np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij"), axis=-1)
        _, idx = cKDTree(self.node_ij).query(ij.reshape(-1, 2))
        return idx.reshape(self.shape).astype(np.int32)

    def nearest_node(self, xy: np.ndarray) -> np.ndarray:
        """Node index ``(Q,)`` nearest to each position ``(2,)`` / ``(Q, 2)`` [m] (grid cells
        clamped to the atlas)."""
        xy = np.ascontiguousarray(np.asarray(xy, dtype=np.float64).reshape(-1, 2))
        out = np.empty(xy.shape[0], dtype=self._lookup.dtype)
        _nearest_nodes(xy, float(self.origin[0]), float(self.origin[1]), float(self.spacing), self._lookup, out)
        return out

    def csi(self, xy: np.ndarray) -> np.ndarray:
        """CSI at robot positions ``(2,)`` or ``(Q, 2)`` [m] -> ``(S, M, K)`` or ``(Q, S, M, K)`` complex64."""
        xy_arr = np.asarray(xy, dtype=np.float64)
        single = xy_arr.ndim == 1
        q = np.ascontiguousarray(xy_arr.reshape(-1, 2))
        out = np.empty((len(q),) + self.csi_shape, dtype=np.complex64)
        b = self.boundary
        atlas_csi_batch(
            q, self.antenna_height, float(self.origin[0]), float(self.origin[1]), self.spacing, self._lookup,
            b["node_map"], b["cell_map"], b["cell_ptr"], b["e_site"], b["e_idx"], b["e_line"],
            self.node_pos, self.a, self.tau, self.doa, self.n_valid, self.f0, self.df, out,
        )  # fmt: skip
        return out[0] if single else out

    def save(self, path: str | Path) -> None:
        save_npz(
            Path(path),
            meta=np.frombuffer(json.dumps(self.meta).encode(), dtype=np.uint8),
            origin=self.origin,
            shape=np.asarray(self.shape),
            node_ij=self.node_ij,
            node_pos=self.node_pos,
            a=self.a,
            tau=self.tau,
            doa=self.doa,
            n_valid=self.n_valid,
            **self.boundary,
        )

    @classmethod
    def load(cls, path: str | Path) -> "ChannelAtlas":
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
            meta = json.loads(arrays.pop("meta").tobytes().decode())
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
            raise InputError(f"{p}: not a readable channel atlas ({exc})") from None
        if meta.get("format") != ATLAS_FORMAT:
            raise InputError(f"{p}: expected atlas format {ATLAS_FORMAT!r}, got {meta.get('format')!r}")
        if not set(BOUNDARY_TABLES) <= set(arrays):
            raise InputError(f"{p}: not a readable channel atlas (no path-set boundary tables)")
        boundary = {k: arrays.pop(k) for k in BOUNDARY_TABLES}
        return cls(meta=meta, boundary=boundary, **arrays)


def build_atlas(
    scene: SceneDescription,
    radio: RadioConfig,
    solver: SolverConfig,
    grid: GridConfig,
    progress: Callable[[int, int], None] | None = None,
    chunk: int = 50,
) -> ChannelAtlas:
    """Ray-trace every grid node (batched), then, on grids of at most
    ``BOUNDARY_MAX_SPACING_M``, locate the path-set boundaries inside the cells where a strong
    path appears or vanishes (more solves), and return the atlas.
    ``progress(done, total)`` counts solved positions (the total grows once the boundary cells
    are known)."""
    origin, shape, node_ij = grid_nodes(scene, grid)
    xy = origin + node_ij * grid.spacing
    pos = np.column_stack([xy, np.full(len(xy), scene.robot_antenna_height)])
    tracer = boundaries.SignedTracer(scene, radio, solver)
    done, total = 0, len(pos)

    def tick(n):
        nonlocal done
        done += n
        if progress is not None:
            progress(done, max(total, done))

    t0 = time.perf_counter()
    tick(0)
    table, sig = tracer.solve_signed(pos, chunk=chunk, progress=tick)
    node_seconds = time.perf_counter() - t0
    a, tau, doa, n_valid, sig = _compact(table.a, table.tau, table.doa, table.valid, sig)
    if grid.spacing <= boundaries.BOUNDARY_MAX_SPACING_M:
        total += len(pos)  # a first guess; bisection solves are counted as they are done
        tables, n_boundary_solves = boundaries.boundary_tables(
            tracer, shape, node_ij, pos, a, tau, doa, n_valid, sig, progress=tick
        )
    else:
        tables, n_boundary_solves = no_boundaries(shape, node_ij), 0
    elapsed = time.perf_counter() - t0
    meta = {
        "format": ATLAS_FORMAT,
        "key": atlas_key(scene, radio, solver, grid),
        "scene_name": scene.name,
        "scene_hash": scene.hash(),
        "radio": dataclasses.asdict(radio),
        "solver": dataclasses.asdict(solver),
        "grid": dataclasses.asdict(grid),
        "boundaries": boundary_settings(),
        "sionna_rt": sionna_version(),
        "antenna_height": scene.robot_antenna_height,
        "ap_names": [ap.name for ap in scene.ap_sites],
        "n_nodes": int(len(pos)),
        "n_boundary_cells": int(len(tables["cell_ptr"]) - 1),
        "n_boundary_solves": int(n_boundary_solves),
        "node_seconds": node_seconds,
        "build_seconds": elapsed,
        "created_unix": time.time(),
    }
    return ChannelAtlas(
        meta=meta,
        origin=origin,
        shape=shape,
        node_ij=node_ij,
        node_pos=pos,
        a=a,
        tau=tau,
        doa=doa,
        n_valid=n_valid,
        boundary=tables,
    )


def atlas_path(key: str) -> Path:
    return cache_dir() / f"{key}.npz"


def get_atlas(
    scene: SceneDescription,
    radio: RadioConfig,
    solver: SolverConfig | None = None,
    grid: GridConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
    rebuild: bool = False,
) -> tuple[ChannelAtlas, bool]:
    """Load the cached atlas for these inputs or build and cache it. Returns (atlas, was_built)."""
    solver = solver or SolverConfig()
    grid = grid or GridConfig()
    path = atlas_path(atlas_key(scene, radio, solver, grid))
    if path.exists() and not rebuild:
        try:
            return ChannelAtlas.load(path), False
        except InputError:
            pass  # a corrupt cache entry is rebuilt, never trusted
    atlas = build_atlas(scene, radio, solver, grid, progress=progress)
    atlas.save(path)
    save_json(path.with_suffix(".json"), {k: v for k, v in atlas.meta.items()} | {"scene": scene.to_dict()})
    return atlas, True


def list_cached() -> list[dict]:
    """Metadata of every cached atlas (from the JSON written beside each)."""
    out = []
    d = cache_dir()
    if not d.exists():
        return out
    for js in sorted(d.glob("*.json")):
        npz = js.with_suffix(".npz")
        if not npz.exists():
            continue
        try:
            meta = json.loads(js.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        meta.pop("scene", None)
        meta["path"] = str(npz)
        meta["size_bytes"] = npz.stat().st_size
        out.append(meta)
    return out


@njit(cache=True, nogil=True)
def _nearest_nodes(xy, x0, y0, spacing, lookup, out):
    """out[q] = lookup[i, j] for the grid cell (i, j) = rint((xy[q] - origin) / spacing),
    clamped to the grid (NaN positions map to cell 0)."""
    nx, ny = lookup.shape
    for q in range(xy.shape[0]):
        fi = np.rint((xy[q, 0] - x0) / spacing)
        fj = np.rint((xy[q, 1] - y0) / spacing)
        i = int(min(max(fi, 0.0), nx - 1.0)) if fi == fi else 0
        j = int(min(max(fj, 0.0), ny - 1.0)) if fj == fj else 0
        out[q] = lookup[i, j]
