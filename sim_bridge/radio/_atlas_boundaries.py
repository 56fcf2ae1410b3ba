"""Path-set boundaries of the channel atlas: where a strong path appears or vanishes between nodes.

The image-source correction moves a node's paths to a nearby position, but it cannot know that
a path is shadowed there, or that its reflection point has left its face. Where the four
corners of a grid cell disagree on a path whose power is at least :data:`BOUNDARY_POWER_DB`
relative to the site's total, the path's validity boundary crosses the cell. In the robot's
plane (fixed antenna height) such a boundary is a straight line: the plane through the path's
image source and the blocking or face edge cuts the plane ``z = h`` in a line. So it is found
by bisecting, with Sionna solves, the two cell edges whose corners disagree, and the line through
the two crossing points decides the path's presence at a query.

A path's identity across positions is its interaction sequence (types, objects, faces) plus its
image source ``node + c tau doa`` (the same point wherever the path exists, to float32 noise).

Example::

    tracer = SignedTracer(scene, radio, solver)
    table, sig = tracer.solve_signed(positions)        # sig (N, S, P) int64 per path
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from rfwm.sim_bridge.radio._atlas_kernels import CORNERS, SPEED_OF_LIGHT
from rfwm.sim_bridge.radio.ray_tracing import PathTable, RayTracer

BOUNDARY_POWER_DB = -15.0  # weaker paths that come and go keep the nearest corner's verdict
BISECTION_STEPS = 5  # a 0.15 m cell edge -> crossing within 2.3 mm
# On coarser grids nearly every cell is a boundary cell and locating the boundaries would cost
# several times the grid itself; such grids (quick runs, tests) take the nearest node's paths.
BOUNDARY_MAX_SPACING_M = 0.2
SOURCE_TOL_M = 0.005  # image sources of one path at two positions agree to well below this
CELL_EDGES = ((0, 1), (0, 2), (1, 3), (2, 3))  # corner pairs (see CORNERS) sharing a cell edge


def path_signatures(paths, valid: np.ndarray) -> np.ndarray:
    """One int64 per path ``(N, S, P)`` hashing, per interaction, its type, object id and box
    face (0 where invalid). A face is two consecutive triangles of a box mesh
    (:mod:`rfwm.sim_bridge.radio.mitsuba_export`): a path refracted out of a different face of
    the same box has another gain, so it is another path."""
    kinds = np.array(paths.interactions).astype(np.int64)
    objects = np.array(paths.objects).astype(np.int64) & 0xFFFF
    faces = (np.array(paths.primitives).astype(np.int64) // 2) & 0xFFFF
    if kinds.ndim == 6:
        kinds, objects, faces = (x[:, :, 0, :, 0, :] for x in (kinds, objects, faces))
    sig = np.zeros(kinds.shape[1:], dtype=np.int64)
    for d in range(kinds.shape[0]):
        sig = sig * np.int64(1_000_003) + (kinds[d] << 32) + (objects[d] << 16) + faces[d]
    return np.where(valid, sig, 0)


class SignedTracer(RayTracer):
    """A :class:`RayTracer` whose :meth:`solve_signed` also returns each path's signature."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        inner, self._sig_parts, self._paths = self._solver, [], None

        def solver(*a, **kw):
            self._paths = inner(*a, **kw)
            return self._paths

        self._solver = solver

    def _solve_chunk(self, positions: np.ndarray) -> PathTable:
        table = super()._solve_chunk(positions)
        self._sig_parts.append(path_signatures(self._paths, table.valid))
        return table

    def solve_signed(
        self, positions: np.ndarray, chunk: int = 50, progress: Callable[[int], None] | None = None
    ) -> tuple[PathTable, np.ndarray]:
        """:meth:`RayTracer.solve` and the paths' signatures ``(N, S, P)`` int64."""
        self._sig_parts = []
        table = self.solve(positions, chunk=chunk, progress=progress)
        p = table.valid.shape[-1]
        sig = np.concatenate([np.pad(s, [(0, 0), (0, 0), (0, p - s.shape[-1])]) for s in self._sig_parts])
        return table, sig


def image_sources(pos: np.ndarray, tau: np.ndarray, doa: np.ndarray) -> np.ndarray:
    """Image source ``(..., S, P, 3)`` of every path from positions ``(..., 3)``, delays, DoAs."""
    return pos[..., None, None, :] + (tau * SPEED_OF_LIGHT)[..., None] * doa.astype(np.float64)


def relative_power(a: np.ndarray) -> np.ndarray:
    """Each path's power over the AP antennas relative to its site's total ``(G, S, P)``."""
    pw = np.sum(np.abs(a.astype(np.complex128)) ** 2, axis=-2)
    return pw / np.maximum(pw.sum(axis=-1, keepdims=True), 1e-300)


def path_identities(src: np.ndarray, sig: np.ndarray, n_valid: np.ndarray):
    """Label every node path ``(G, S, P)`` int64 (-1: no path) so that paths with the same
    signature and image sources within :data:`SOURCE_TOL_M` share a label; returns the labels,
    and per label its site, signature and image source."""
    g_, s_, p_ = sig.shape
    labels = -np.ones((g_, s_, p_), dtype=np.int64)
    valid = np.arange(p_)[None, None, :] < n_valid[..., None]
    rep_site, rep_sig, rep_src = [], [], []
    for s in range(s_):
        g_idx, p_idx = np.nonzero(valid[:, s])
        pts, sg = src[g_idx, s, p_idx], sig[g_idx, s, p_idx]
        ids = -np.ones(len(pts), dtype=np.int64)
        for u in np.unique(sg):
            sub = np.flatnonzero(sg == u)
            while True:
                free = sub[ids[sub] < 0]
                if len(free) == 0:
                    break
                near = free[np.linalg.norm(pts[free] - pts[free[0]], axis=1) < SOURCE_TOL_M]
                ids[near] = len(rep_site)
                rep_site.append(s), rep_sig.append(u), rep_src.append(pts[free[0]])
        labels[g_idx, s, p_idx] = ids
    return labels, np.array(rep_site), np.array(rep_sig, dtype=np.int64), np.array(rep_src).reshape(-1, 3)


@dataclass
class CellPaths:
    """One site's paths in one cell: ``idx`` (L, 4) each label's path index at the four corners
    (-1: absent), ``labels`` (L,), ``strong`` (L,) bool (at or above the boundary power)."""

    idx: np.ndarray
    labels: np.ndarray
    strong: np.ndarray


def cell_paths(corners: np.ndarray, s: int, labels: np.ndarray, power: np.ndarray, floor: float) -> CellPaths:
    """The union of the paths of site ``s`` at the cell's corner nodes ``corners`` (4,)."""
    lab = labels[corners, s]  # (4, P)
    union = np.unique(lab[lab >= 0])
    idx = -np.ones((len(union), 4), dtype=np.int64)
    strong = np.zeros(len(union), dtype=bool)
    for c in range(4):
        p = np.flatnonzero(lab[c] >= 0)
        k = np.searchsorted(union, lab[c, p])
        idx[k, c] = p
        strong[k] |= power[corners[c], s, p] >= floor
    return CellPaths(idx=idx, labels=union, strong=strong)


def boundary_tasks(cells: np.ndarray, node_map: np.ndarray, labels, power):
    """Cells crossed by a strong path's boundary on exactly two edges, and the edges to bisect.

    Returns ``per_cell`` {cell row: [(site, CellPaths, {label: [(edge key), ...]})]} and
    ``tasks`` {(g_present, g_absent, site, label): None} (ordered, de-duplicated).
    """
    floor = 10 ** (BOUNDARY_POWER_DB / 10)
    per_cell, tasks = {}, {}
    n_sites = labels.shape[1]
    for row, (ci, cj) in enumerate(cells):
        corners = node_map[ci + CORNERS[:, 0], cj + CORNERS[:, 1]]
        entries, marked = [], False
        for s in range(n_sites):
            cp = cell_paths(corners, s, labels, power, floor)
            present = cp.idx >= 0
            mixed = cp.strong & ~present.all(axis=1)
            edges = {}
            for k in np.flatnonzero(mixed):
                cut = [(u, v) for u, v in CELL_EDGES if present[k, u] != present[k, v]]
                if len(cut) != 2:
                    continue
                keys = []
                for u, v in cut:
                    gin, gout = (corners[u], corners[v]) if present[k, u] else (corners[v], corners[u])
                    key = (int(gin), int(gout), s, int(cp.labels[k]))
                    tasks[key] = None
                    keys.append(key)
                edges[int(cp.labels[k])] = keys
            entries.append((s, cp, edges))
            marked |= bool(mixed.any())
        if marked:
            per_cell[row] = entries
    return per_cell, list(tasks)


def bisect_crossings(tracer: SignedTracer, tasks, node_pos, rep_sig, rep_src, progress=None) -> tuple[dict, int]:
    """Where each task's path vanishes between its two nodes: {task: crossing (3,)}, found by
    :data:`BISECTION_STEPS` batched solves at the interval midpoints (shared midpoints solved
    once), and the number of positions solved."""
    if not tasks:
        return {}, 0
    t = np.array(tasks, dtype=np.int64)
    inside, outside = node_pos[t[:, 0]].copy(), node_pos[t[:, 1]].copy()
    site, label = t[:, 2], t[:, 3]
    n_solved = 0
    for _ in range(BISECTION_STEPS):
        mid = 0.5 * (inside + outside)
        points, inverse = np.unique(np.round(mid, 9), axis=0, return_inverse=True)
        table, sig = tracer.solve_signed(points, progress=progress)
        n_solved += len(points)
        src = image_sources(table.positions, table.tau, table.doa)  # (U, S, P, 3)
        q = inverse.reshape(-1)
        same_sig = (sig[q, site] == rep_sig[label][:, None]) & table.valid[q, site]
        close = np.linalg.norm(src[q, site] - rep_src[label][:, None, :], axis=-1) < SOURCE_TOL_M
        has = np.any(same_sig & close, axis=1)
        inside = np.where(has[:, None], mid, inside)
        outside = np.where(has[:, None], outside, mid)
    cross = 0.5 * (inside + outside)
    return {task: cross[i] for i, task in enumerate(tasks)}, n_solved


def presence_line(x1: np.ndarray, x2: np.ndarray, corner_xy: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Line ``(a, b, c)`` through crossings ``x1``, ``x2`` (2,), unit normal, positive on the
    side of the corners ``corner_xy`` (4, 2) where ``present``; NaN if they do not split so."""
    d = x2 - x1
    n = np.array([-d[1], d[0]])
    norm = np.linalg.norm(n)
    if norm < 1e-6:
        return np.full(3, np.nan)
    n /= norm
    line = np.array([n[0], n[1], -n @ x1])
    side = corner_xy @ line[:2] + line[2]
    if np.all((side >= 0) == present):
        return line
    if np.all((side < 0) == present):
        return -line
    return np.full(3, np.nan)


def cell_entries(cells, node_map, node_pos, per_cell, crossings):
    """Flatten the boundary cells into the query tables: ``cell_map`` (nx, ny) int32 (-1: not a
    boundary cell), ``cell_ptr`` (C+1,), ``e_site`` (E,), ``e_idx`` (E, 4), ``e_line`` (E, 3)."""
    cell_map = -np.ones(node_map.shape, dtype=np.int32)
    ptr, sites, idxs, lines = [0], [], [], []
    for row in sorted(per_cell):
        ci, cj = cells[row]
        corners = node_map[ci + CORNERS[:, 0], cj + CORNERS[:, 1]]
        corner_xy = node_pos[corners, :2]
        for s, cp, edges in per_cell[row]:
            for k, lab in enumerate(cp.labels):
                present = cp.idx[k] >= 0
                if present.all():
                    line = np.array([0.0, 0.0, 1.0])
                elif int(lab) in edges:
                    x1, x2 = (crossings[key][:2] for key in edges[int(lab)])
                    line = presence_line(x1, x2, corner_xy, present)
                else:
                    line = np.full(3, np.nan)
                sites.append(s), idxs.append(cp.idx[k]), lines.append(line)
        cell_map[ci, cj] = len(ptr) - 1
        ptr.append(len(sites))
    return {
        "cell_map": cell_map,
        "cell_ptr": np.asarray(ptr, dtype=np.int32),
        "e_site": np.asarray(sites, dtype=np.int32).reshape(-1),
        "e_idx": np.asarray(idxs, dtype=np.int32).reshape(-1, 4),
        "e_line": np.asarray(lines, dtype=np.float64).reshape(-1, 3),
    }


def full_cells(node_map: np.ndarray) -> np.ndarray:
    """Cells ``(C, 2)`` (lower-left corner index) whose four corners are all atlas nodes."""
    inner = node_map[:-1, :-1] >= 0
    for di, dj in CORNERS[1:]:
        inner &= node_map[di : node_map.shape[0] - 1 + di, dj : node_map.shape[1] - 1 + dj] >= 0
    return np.argwhere(inner)


def boundary_tables(tracer: SignedTracer, shape, node_ij, node_pos, a, tau, doa, n_valid, sig, progress=None):
    """The boundary-cell query tables (see :func:`cell_entries`, plus ``node_map`` (nx, ny) int32,
    -1 where no node) and the number of positions solved to place the boundaries."""
    node_map = -np.ones(tuple(shape), dtype=np.int64)
    node_map[node_ij[:, 0], node_ij[:, 1]] = np.arange(len(node_ij))
    labels, _, rep_sig, rep_src = path_identities(image_sources(node_pos, tau, doa), sig, n_valid)
    cells = full_cells(node_map)
    per_cell, tasks = boundary_tasks(cells, node_map, labels, relative_power(a))
    crossings, n_solved = bisect_crossings(tracer, tasks, node_pos, rep_sig, rep_src, progress)
    tables = cell_entries(cells, node_map, node_pos, per_cell, crossings)
    tables["node_map"] = node_map.astype(np.int32)
    return tables, n_solved
