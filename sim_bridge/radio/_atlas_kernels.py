"""Numba kernels of the channel atlas query (image-source displacement correction)."""

from __future__ import annotations

import numba as nb
import numpy as np

SPEED_OF_LIGHT = 299_792_458.0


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
    n_s, n_m, _ = a.shape
    n_k = out.shape[2]
    two_pi = 2.0 * np.pi
    for s in range(n_s):
        for m in range(n_m):
            for k in range(n_k):
                out[s, m, k] = 0.0
        for p in range(n_valid[s]):
            length = tau[s, p] * SPEED_OF_LIGHT
            sx = node_pos[0] + length * doa[s, p, 0] - query[0]
            sy = node_pos[1] + length * doa[s, p, 1] - query[1]
            sz = node_pos[2] + length * doa[s, p, 2] - query[2]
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
            for m in range(n_m):
                coef = complex(a[s, m, p]) * scale
                ph = rot
                for k in range(n_k):
                    out[s, m, k] += coef * ph
                    ph *= step
    return out


@nb.njit(cache=True, nogil=True)
def corrected_csi_batch(node_idx, node_pos, a, tau, doa, n_valid, queries, f0, df, out):
    """Batched :func:`corrected_csi`: ``queries`` (Q, 3), ``node_idx`` (Q,), ``out`` (Q, S, M, K)."""
    for q in range(queries.shape[0]):
        g = node_idx[q]
        corrected_csi(node_pos[g], a[g], tau[g], doa[g], n_valid[g], queries[q], f0, df, out[q])
    return out
