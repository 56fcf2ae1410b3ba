"""Numba kernels of the channel atlas query (image-source displacement correction, path-set
boundaries)."""

from __future__ import annotations

import numba as nb
import numpy as np

SPEED_OF_LIGHT = 299_792_458.0

# (di, dj) of the four corners of a grid cell, in the order of the cells' entry columns
CORNERS = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], dtype=np.int64)


@nb.njit(cache=True, fastmath=False, nogil=True, inline="always")
def _add_path(node_pos, a_sp, tau_p, doa_p, query, f0, df, out_s):
    """Add one path, moved from ``node_pos`` to ``query`` (image source), to ``out_s`` (M, K)."""
    two_pi = 2.0 * np.pi
    length = tau_p * SPEED_OF_LIGHT
    sx = node_pos[0] + length * doa_p[0] - query[0]
    sy = node_pos[1] + length * doa_p[1] - query[1]
    sz = node_pos[2] + length * doa_p[2] - query[2]
    new_len = np.sqrt(sx * sx + sy * sy + sz * sz)
    new_tau = new_len / SPEED_OF_LIGHT
    scale = length / new_len
    # exp(-j 2 pi f tau) with the phase reduced modulo one cycle in float64
    c0 = f0 * new_tau
    c0 -= np.floor(c0)
    cd = df * new_tau
    cd -= np.floor(cd)
    rot = np.cos(two_pi * c0) - 1j * np.sin(two_pi * c0)
    step = np.cos(two_pi * cd) - 1j * np.sin(two_pi * cd)
    for m in range(out_s.shape[0]):
        coef = complex(a_sp[m]) * scale
        ph = rot
        for k in range(out_s.shape[1]):
            out_s[m, k] += coef * ph
            ph *= step


@nb.njit(cache=True, fastmath=False, nogil=True)
def corrected_csi(node_pos, a, tau, doa, n_valid, query, f0, df, out):
    """CSI at ``query`` (3,) from one node's paths, written into ``out`` ``(S, M, K)`` complex64.

    Each path is treated as arriving from an image source at distance ``L = c tau`` along
    its direction of arrival ``doa``; moving the antenna from ``node_pos`` to ``query``
    changes its length to ``L' = |src - query|``, its delay to ``L'/c`` and its spreading
    gain by ``L/L'`` (exact for LoS and specular reflections off the same planar faces).
    ``a`` (S, M, P) complex64, ``tau`` (S, P) float64, ``doa`` (S, P, 3) float32,
    ``n_valid`` (S,) int; subcarrier k has frequency ``f0 + k*df`` [Hz].
    """
    out[:] = 0.0
    for s in range(a.shape[0]):
        for p in range(n_valid[s]):
            _add_path(node_pos, a[s, :, p], tau[s, p], doa[s, p], query, f0, df, out[s])
    return out


@nb.njit(cache=True, nogil=True)
def corrected_csi_batch(node_idx, node_pos, a, tau, doa, n_valid, queries, f0, df, out):
    """Batched :func:`corrected_csi`: ``queries`` (Q, 3), ``node_idx`` (Q,), ``out`` (Q, S, M, K)."""
    for q in range(queries.shape[0]):
        g = node_idx[q]
        corrected_csi(node_pos[g], a[g], tau[g], doa[g], n_valid[g], queries[q], f0, df, out[q])
    return out


@nb.njit(cache=True, nogil=True)
def _cell_csi(ci, cj, cell, node_map, cell_ptr, e_site, e_idx, e_line, node_pos, a, tau, doa, query, f0, df, out):
    """CSI at ``query`` in a boundary cell from its entries: entry e is path ``e_idx[e, c]`` of
    corner c (-1: absent there), present at (x, y) iff ``e_line . (x, y, 1) >= 0``, or, where
    the line is NaN, iff the nearest corner has it; taken from the nearest corner that has it."""
    out[:] = 0.0
    x, y = query[0], query[1]
    dist = np.empty(4)
    corner = np.empty(4, dtype=np.int64)
    nearest = 0
    for c in range(4):
        g = node_map[ci + CORNERS[c, 0], cj + CORNERS[c, 1]]
        corner[c] = g
        dist[c] = (node_pos[g, 0] - x) ** 2 + (node_pos[g, 1] - y) ** 2
        if dist[c] < dist[nearest]:
            nearest = c
    for e in range(cell_ptr[cell], cell_ptr[cell + 1]):
        la, lb, lc = e_line[e, 0], e_line[e, 1], e_line[e, 2]
        if la == la:
            if la * x + lb * y + lc < 0.0:
                continue
        elif e_idx[e, nearest] < 0:
            continue
        src = -1
        for c in range(4):
            if e_idx[e, c] >= 0 and (src < 0 or dist[c] < dist[src]):
                src = c
        g, p, s = corner[src], e_idx[e, src], e_site[e]
        _add_path(node_pos[g], a[g, s, :, p], tau[g, s, p], doa[g, s, p], query, f0, df, out[s])


@nb.njit(cache=True, nogil=True)
def atlas_csi_batch(
    xy, height, x0, y0, spacing, lookup, node_map, cell_map, cell_ptr, e_site, e_idx, e_line,
    node_pos, a, tau, doa, n_valid, f0, df, out,
):  # fmt: skip
    """CSI ``out`` (Q, S, M, K) at positions ``xy`` (Q, 2) [m] (antenna at ``height``).

    A position in a boundary cell (``cell_map[floor((xy - origin) / spacing)] >= 0``: a cell
    across which a strong path appears or vanishes) sums that cell's entries
    (:func:`_cell_csi`); elsewhere the nearest node's paths (``lookup``, cells clamped to the
    grid, NaN positions map to cell 0) are moved to the position (:func:`corrected_csi`).
    """
    nx, ny = lookup.shape
    query = np.empty(3)
    for q in range(xy.shape[0]):
        query[0], query[1], query[2] = xy[q, 0], xy[q, 1], height
        fx = (xy[q, 0] - x0) / spacing
        fy = (xy[q, 1] - y0) / spacing
        ok = fx == fx and fy == fy
        i = int(min(max(np.rint(fx), 0.0), nx - 1.0)) if ok else 0
        j = int(min(max(np.rint(fy), 0.0), ny - 1.0)) if ok else 0
        if ok and 0.0 <= fx < nx - 1.0 and 0.0 <= fy < ny - 1.0:
            ci, cj = int(np.floor(fx)), int(np.floor(fy))
            cell = cell_map[ci, cj]
            if cell >= 0:
                _cell_csi(ci, cj, cell, node_map, cell_ptr, e_site, e_idx, e_line, node_pos, a, tau, doa, query, f0,
                          df, out[q])  # fmt: skip
                continue
        g = lookup[i, j]
        corrected_csi(node_pos[g], a[g], tau[g], doa[g], n_valid[g], query, f0, df, out[q])
    return out
