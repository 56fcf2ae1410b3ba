"""Delay embeddings and Vietoris-Rips persistence diagrams (paper Sec. III-B).

``persistence_diagrams(points)`` equals ``ripser.ripser(points, maxdim=1)["dgms"]`` as
multisets; see :mod:`rfwm.representations._rips_kernels` for the algorithm.
"""

from __future__ import annotations

import numpy as np

from rfwm.infra.errors import InputError
from rfwm.representations import _rips_kernels as RK


def _as_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(f"{name} must be an integer, got {value!r}")
    if int(value) < minimum:
        raise InputError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def delay_embedding(x, dim: int, delay: int = 1) -> np.ndarray:
    """Time-delay (Takens) embedding.

    ``x`` of shape (T,) gives points (T - (dim-1)*delay, dim) with row ``i`` =
    ``(x[i], x[i+delay], ..., x[i+(dim-1)*delay])``. A multichannel series (T, C) gives
    (T - (dim-1)*delay, dim*C) with column ``lag*C + c`` = ``x[i + lag*delay, c]``.
    """
    x = np.asarray(x)
    if x.ndim not in (1, 2):
        raise InputError(f"delay_embedding expects a (T,) or (T, C) series, got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x):
        raise InputError(f"delay_embedding expects a real numeric series, got dtype {x.dtype}")
    dim = _as_int("dim", dim, 1)
    delay = _as_int("delay", delay, 1)
    n = x.shape[0] - (dim - 1) * delay
    if n < 1:
        raise InputError(
            f"series of length {x.shape[0]} is too short for dim={dim}, delay={delay} "
            f"(needs at least {(dim - 1) * delay + 1} samples)"
        )
    idx = np.arange(n)[:, None] + delay * np.arange(dim)[None, :]
    pts = x[idx]  # (n, dim) or (n, dim, C)
    return np.ascontiguousarray(pts.reshape(n, -1), dtype=np.float64)


def _threshold_arg(threshold) -> float:
    if threshold is None or threshold == np.inf:
        return -1.0
    t = float(threshold)
    if not np.isfinite(t) and t != np.inf or t < 0:
        raise InputError(f"threshold must be a non-negative number or None, got {threshold!r}")
    return t


def persistence_diagrams(points, maxdim: int = 1, threshold: float | None = None) -> list[np.ndarray]:
    """Vietoris-Rips persistence diagrams of a point cloud.

    Parameters
    ----------
    points : (N, d) real array (N >= 1)
    maxdim : 0 or 1
    threshold : maximum edge length; ``None`` uses ripser's default (the enclosing radius)

    Returns
    -------
    ``[H0, H1]`` (``[H0]`` for ``maxdim=0``), each float64 (n, 2) of (birth, death), deaths of
    essential classes ``inf``. Values are float32-rounded distances, as in ripser. Rows are
    sorted by (birth, death).
    """
    pts = np.asarray(points)
    if pts.ndim == 1:
        pts = pts[:, None]
    if pts.ndim != 2:
        raise InputError(f"points must be an (N, d) array, got shape {pts.shape}")
    if not np.issubdtype(pts.dtype, np.number) or np.iscomplexobj(pts):
        raise InputError(f"points must be real numeric, got dtype {pts.dtype}")
    if pts.shape[0] == 0:
        raise InputError("points is empty (N = 0)")
    if not np.all(np.isfinite(pts)):
        raise InputError("points contain NaN/Inf")
    if maxdim not in (0, 1):
        raise InputError(f"maxdim must be 0 or 1, got {maxdim!r}")
    dist = RK.pairwise_distances_f32(np.ascontiguousarray(pts, dtype=np.float64))
    h0, h1 = RK.rips_diagrams(dist, _threshold_arg(threshold), int(maxdim))
    out = [_sorted(h0), _sorted(h1)]
    return out[: maxdim + 1]


def _sorted(d: np.ndarray) -> np.ndarray:
    if d.shape[0] < 2:
        return d
    return d[np.lexsort((d[:, 1], d[:, 0]))]
