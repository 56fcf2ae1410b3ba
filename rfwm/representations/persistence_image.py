"""Persistence images (Adams et al. 2017), numba rasteriser equal to persim's.

``persistence_image(dgm, birth_range, pers_range, pixel_size, sigma, weight, weight_params)``
equals ``persim.PersistenceImager(birth_range=..., pers_range=..., pixel_size=...,
weight=..., weight_params=..., kernel_params={"sigma": sigma}).transform(dgm)``: the same
pixel grid, the same Gaussian CDF (scipy's ``erfc``) and the same order of floating point
operations. ``sigma`` is a *covariance* as in persim: a scalar variance or a diagonal 2x2
matrix. The image has shape ``(n_birth_pixels, n_persistence_pixels)``.

Unlike persim, infinite deaths never give NaN: ``infinite="drop"`` (default) leaves them
out, ``infinite="clip"`` places them at persistence ``pers_range[1]`` (the top edge of the
requested range). H0 diagrams (all births 0) need a ``birth_range`` that contains 0, e.g.
``(-pixel_size/2, pixel_size/2)`` for a one-column image.
"""
from __future__ import annotations

import numpy as np
from numba import njit
from scipy.special import erfc

from ..errors import InputError

WEIGHTS = ("persistence", "linear_ramp")


class ImageGrid:
    """The pixel grid persim builds for ``(birth_range, pers_range, pixel_size)``."""

    def __init__(self, birth_range, pers_range, pixel_size):
        try:
            b0, b1 = (float(v) for v in birth_range)
            p0, p1 = (float(v) for v in pers_range)
            ps = float(pixel_size)
        except (TypeError, ValueError):
            raise InputError(f"birth_range/pers_range must be (low, high) pairs and pixel_size a number, "
                             f"got {birth_range!r}, {pers_range!r}, {pixel_size!r}") from None
        if not all(np.isfinite([b0, b1, p0, p1, ps])) or ps <= 0:
            raise InputError(f"ranges and pixel_size must be finite and pixel_size > 0, got {birth_range}, {pers_range}, {pixel_size}")
        nb, np_ = int((b1 - b0) / ps), int((p1 - p0) / ps)
        if nb < 1 or np_ < 1:
            raise InputError(f"image would have {nb}x{np_} pixels: ranges {birth_range}, {pers_range} "
                             f"must each span at least pixel_size={ps}")
        self.birth_range, self.pers_range, self.pixel_size = (b0, b1), (p0, p1), ps
        self.resolution = (nb, np_)
        self.bpnts = np.linspace(b0, b1 + ps, nb + 1, endpoint=False, dtype=np.float64)
        self.ppnts = np.linspace(p0, p1 + ps, np_ + 1, endpoint=False, dtype=np.float64)


def _stddevs(sigma) -> tuple[float, float]:
    s = np.asarray(sigma, dtype=np.float64)
    if s.ndim == 0:
        sb = sp = float(s)
    elif s.shape == (2, 2):
        if s[0, 1] != 0.0 or s[1, 0] != 0.0:
            raise InputError("correlated kernels (off-diagonal sigma) are not supported; give a variance or a diagonal covariance")
        sb, sp = float(s[0, 0]), float(s[1, 1])
    else:
        raise InputError(f"sigma must be a variance or a 2x2 diagonal covariance, got shape {s.shape}")
    if not (sb > 0 and sp > 0 and np.isfinite(sb) and np.isfinite(sp)):
        raise InputError(f"sigma (a variance) must be positive and finite, got {sigma!r}")
    return float(np.sqrt(sb)), float(np.sqrt(sp))


def point_weights(pers: np.ndarray, weight: str, weight_params: dict | None) -> np.ndarray:
    """persim's weight functions on persistence values (same arithmetic)."""
    params = dict(weight_params or {})
    if weight == "persistence":
        n = float(params.pop("n", 1.0))
        if params:
            raise InputError(f"unknown weight_params for 'persistence': {sorted(params)}")
        return pers ** n
    if weight == "linear_ramp":
        low, high = float(params.pop("low", 0.0)), float(params.pop("high", 1.0))
        start, end = float(params.pop("start", 0.0)), float(params.pop("end", 1.0))
        if params:
            raise InputError(f"unknown weight_params for 'linear_ramp': {sorted(params)}")
        w = (pers - start) * (high - low) / (end - start) + low
        w = np.where(pers < start, low, w)
        return np.where(pers > end, high, w)
    raise InputError(f"unknown weight {weight!r}; valid: {', '.join(WEIGHTS)}")


def birth_persistence(diagram, pers_top: float, infinite: str) -> np.ndarray:
    """(n, 2) birth/death -> finite (m, 2) birth/persistence, handling infinite deaths."""
    d = np.asarray(diagram, dtype=np.float64)
    if d.size == 0:
        return np.zeros((0, 2))
    if d.ndim != 2 or d.shape[1] != 2:
        raise InputError(f"a persistence diagram must have shape (n, 2), got {d.shape}")
    if np.isnan(d).any() or np.isinf(d[:, 0]).any():
        raise InputError("persistence diagram has NaN values or infinite births")
    bp = d.copy()
    bp[:, 1] = d[:, 1] - d[:, 0]
    inf = np.isinf(d[:, 1])
    if infinite == "drop":
        bp = bp[~inf]
    elif infinite == "clip":
        bp[inf, 1] = pers_top
    else:
        raise InputError(f"infinite must be 'drop' or 'clip', got {infinite!r}")
    return bp


def _norm_cdf(x):
    return erfc(-x / np.sqrt(2.0)) / 2.0


@njit(cache=True, nogil=True)
def accumulate_images(cdf_b, cdf_p, weights, image_index, out):
    """out[image_index[i]] += weights[i] * (pixel integrals of point i), persim's arithmetic.

    cdf_b : (M, nb+1) Gaussian CDF at the birth grid nodes of each point
    cdf_p : (M, np+1) same at the persistence nodes; out : (n_images, nb, np)
    """
    nb = out.shape[1]
    npx = out.shape[2]
    for i in range(cdf_b.shape[0]):
        w = weights[i]
        img = out[image_index[i]]
        for a in range(nb):
            b0 = cdf_b[i, a]
            b1 = cdf_b[i, a + 1]
            for c in range(npx):
                c11 = cdf_p[i, c + 1] * b1
                c01 = cdf_p[i, c + 1] * b0
                c10 = cdf_p[i, c] * b1
                c00 = cdf_p[i, c] * b0
                img[a, c] += w * (c11 - c01 - c10 + c00)


def rasterize(points_bp: np.ndarray, image_index: np.ndarray, n_images: int, grid: ImageGrid,
              sigma=1.0, weight: str = "persistence", weight_params: dict | None = None) -> np.ndarray:
    """Images (n_images, nb, np) of birth/persistence points, point ``i`` into ``image_index[i]``."""
    sb, sp = _stddevs(sigma)
    out = np.zeros((n_images,) + grid.resolution, dtype=np.float64)
    if points_bp.shape[0] == 0:
        return out
    w = np.ascontiguousarray(point_weights(points_bp[:, 1], weight, weight_params), dtype=np.float64)
    cdf_b = _norm_cdf((grid.bpnts[None, :] - points_bp[:, 0:1]) / sb)
    cdf_p = _norm_cdf((grid.ppnts[None, :] - points_bp[:, 1:2]) / sp)
    accumulate_images(np.ascontiguousarray(cdf_b), np.ascontiguousarray(cdf_p), w,
                      np.ascontiguousarray(image_index, dtype=np.int64), out)
    return out


def persistence_image(diagram, birth_range, pers_range, pixel_size, sigma=1.0, weight: str = "persistence",
                      weight_params: dict | None = None, infinite: str = "drop") -> np.ndarray:
    """Persistence image of one (n, 2) birth/death diagram; shape (n_birth_px, n_pers_px)."""
    grid = ImageGrid(birth_range, pers_range, pixel_size)
    bp = birth_persistence(diagram, grid.pers_range[1], infinite)
    return rasterize(bp, np.zeros(bp.shape[0], dtype=np.int64), 1, grid, sigma, weight, weight_params)[0]
