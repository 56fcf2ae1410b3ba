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

import math
from functools import lru_cache

import llvmlite.binding as llvm
import numpy as np
from numba import njit, types
from numba.extending import get_cython_function_address

from rfwm.infra.errors import InputError
from rfwm.representations._memo import memoised_when_hashable

WEIGHTS = ("persistence", "linear_ramp")

# scipy's own double erfc (the function behind scipy.special.erfc, which persim's Gaussian
# CDF uses), called from numba: the kernels evaluate the CDFs bit-for-bit as persim does.
# Bound by symbol name (re-registered at every import), so the compiled kernels cache.
llvm.add_symbol("rfwm_scipy_erfc", get_cython_function_address("scipy.special.cython_special", "__pyx_fuse_1erfc"))
_erfc = types.ExternalFunction("rfwm_scipy_erfc", types.float64(types.float64))
_SQRT2 = float(np.sqrt(2.0))


class ImageGrid:
    """The pixel grid persim builds for ``(birth_range, pers_range, pixel_size)``."""

    def __init__(self, birth_range, pers_range, pixel_size):
        try:
            b0, b1 = (float(v) for v in birth_range)
            p0, p1 = (float(v) for v in pers_range)
            ps = float(pixel_size)
        except (TypeError, ValueError):
            raise InputError(
                f"birth_range/pers_range must be (low, high) pairs and pixel_size a number, "
                f"got {birth_range!r}, {pers_range!r}, {pixel_size!r}"
            ) from None
        if not all(np.isfinite([b0, b1, p0, p1, ps])) or ps <= 0:
            raise InputError(
                f"ranges and pixel_size must be finite and pixel_size > 0, got {birth_range}, {pers_range}, {pixel_size}"
            )
        nb, np_ = int((b1 - b0) / ps), int((p1 - p0) / ps)
        if nb < 1 or np_ < 1:
            raise InputError(
                f"image would have {nb}x{np_} pixels: ranges {birth_range}, {pers_range} "
                f"must each span at least pixel_size={ps}"
            )
        self.birth_range, self.pers_range, self.pixel_size = (b0, b1), (p0, p1), ps
        self.resolution = (nb, np_)
        self.bpnts = np.linspace(b0, b1 + ps, nb + 1, endpoint=False, dtype=np.float64)
        self.ppnts = np.linspace(p0, p1 + ps, np_ + 1, endpoint=False, dtype=np.float64)
        self.bpnts.flags.writeable = False  # shared by the cache below
        self.ppnts.flags.writeable = False


@lru_cache(maxsize=256)
def _cached_grid(b0: float, b1: float, p0: float, p1: float, ps: float) -> ImageGrid:
    return ImageGrid((b0, b1), (p0, p1), ps)


def image_grid(birth_range, pers_range, pixel_size) -> ImageGrid:
    """:class:`ImageGrid`, cached per parameter set (the per-window path builds it once)."""
    try:
        key = tuple(float(v) for v in birth_range) + tuple(float(v) for v in pers_range) + (float(pixel_size),)
    except (TypeError, ValueError):
        return ImageGrid(birth_range, pers_range, pixel_size)  # raises the one-line error
    if len(key) != 5:
        return ImageGrid(birth_range, pers_range, pixel_size)
    return _cached_grid(*key)


def kernel_stddevs(sigma) -> tuple[float, float]:
    if type(sigma) is float and 0 < sigma < np.inf:  # the common case, without numpy
        sd = math.sqrt(sigma)  # correctly rounded, as np.sqrt
        return sd, sd
    s = np.asarray(sigma, dtype=np.float64)
    if s.ndim == 0:
        sb = sp = float(s)
    elif s.shape == (2, 2):
        if s[0, 1] != 0.0 or s[1, 0] != 0.0:
            raise InputError(
                "correlated kernels (off-diagonal sigma) are not supported; give a variance or a diagonal covariance"
            )
        sb, sp = float(s[0, 0]), float(s[1, 1])
    else:
        raise InputError(f"sigma must be a variance or a 2x2 diagonal covariance, got shape {s.shape}")
    if not (sb > 0 and sp > 0 and np.isfinite(sb) and np.isfinite(sp)):
        raise InputError(f"sigma (a variance) must be positive and finite, got {sigma!r}")
    return float(np.sqrt(sb)), float(np.sqrt(sp))


def point_weights(pers: np.ndarray, weight: str, weight_params: dict | None) -> np.ndarray:
    """persim's weight functions on persistence values (same arithmetic)."""
    n = persistence_exponent(weight, weight_params)
    if n is not None:
        return pers**n
    params = dict(weight_params or {})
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


@njit(cache=True, nogil=True)
def _norm_cdf_row(nodes, centre, std, out):
    """out[j] = Phi((nodes[j] - centre) / std), as persim computes it: erfc(-x / sqrt 2) / 2.

    scipy's erfc is exactly 2.0 for arguments <= -6 and exactly 0.0 for >= 27 (checked on
    dense grids in the tests), so those nodes skip the call."""
    for j in range(nodes.shape[0]):
        arg = -((nodes[j] - centre) / std) / _SQRT2
        if arg <= -6.0:
            out[j] = 1.0
        elif arg >= 27.0:
            out[j] = 0.0
        else:
            out[j] = _erfc(arg) / 2.0


@njit(cache=True, nogil=True)
def _add_point(img, cdf_b, cdf_p, w):
    """img += w * (the pixel integrals of one point), persim's order of operations."""
    for a in range(img.shape[0]):
        b0 = cdf_b[a]
        b1 = cdf_b[a + 1]
        for c in range(img.shape[1]):
            c11 = cdf_p[c + 1] * b1
            c01 = cdf_p[c + 1] * b0
            c10 = cdf_p[c] * b1
            c00 = cdf_p[c] * b0
            img[a, c] += w * (c11 - c01 - c10 + c00)


@njit(cache=True, nogil=True)
def accumulate_images(points_bp, weights, image_index, bpnts, ppnts, sb, sp, out):
    """out[image_index[i]] += weights[i] * (pixel integrals of point i), persim's arithmetic.

    points_bp : (M, 2) birth/persistence; bpnts (nb+1,), ppnts (np+1,) the grid nodes;
    sb, sp the kernel's standard deviations; out : (n_images, nb, np)
    """
    cdf_b = np.empty(bpnts.shape[0])
    cdf_p = np.empty(ppnts.shape[0])
    for i in range(points_bp.shape[0]):
        _norm_cdf_row(bpnts, points_bp[i, 0], sb, cdf_b)
        _norm_cdf_row(ppnts, points_bp[i, 1], sp, cdf_p)
        _add_point(out[image_index[i]], cdf_b, cdf_p, weights[i])


@njit(cache=True, nogil=True)
def _finite_births(pairs):
    for i in range(pairs.shape[0]):
        if np.isnan(pairs[i, 0]) or np.isnan(pairs[i, 1]) or np.isinf(pairs[i, 0]):
            return False
    return True


@njit(cache=True, nogil=True)
def cdf_scratch(bpnts, ppnts):
    """The CDF row buffers :func:`add_pair_to_image` fills: (cdf_b, cdf_p, cdf_b_birth)."""
    return np.empty(bpnts.shape[0]), np.empty(ppnts.shape[0]), np.full(1, np.nan)


@njit(cache=True, nogil=True)
def add_pair_to_image(img, birth, death, plan, bpnts, ppnts, cdf_b, cdf_p, cdf_b_birth):
    """img += the pixel integrals of one (birth, death) pair, 'persistence'-weighted.
    ``plan`` = (sb, sp, n_exp, clip_infinite, pers_top): kernel std devs, the weight's
    exponent, and what an infinite death becomes (dropped, or persistence pers_top).
    ``cdf_b_birth[0]`` is the birth ``cdf_b`` holds (NaN: none yet), so a run of equal
    births (every H0 pair is born at 0) evaluates the birth CDF once."""
    pers = death - birth
    if np.isinf(death):
        if plan[3] == 0.0:
            return
        pers = plan[4]
    w = pers if plan[2] == 1.0 else pers ** plan[2]
    if birth != cdf_b_birth[0]:
        _norm_cdf_row(bpnts, birth, plan[0], cdf_b)
        cdf_b_birth[0] = birth
    _norm_cdf_row(ppnts, pers, plan[1], cdf_p)
    _add_point(img, cdf_b, cdf_p, w)


@njit(cache=True, nogil=True)
def diagram_image_kernel(dgm, plan, bpnts, ppnts, out):
    """One diagram (n, 2) -> ``out`` (nb, np). Returns -1 for a NaN or an infinite birth."""
    if not _finite_births(dgm):
        return -1
    cdf_b, cdf_p, cdf_b_birth = cdf_scratch(bpnts, ppnts)
    for i in range(dgm.shape[0]):
        add_pair_to_image(out, dgm[i, 0], dgm[i, 1], plan, bpnts, ppnts, cdf_b, cdf_p, cdf_b_birth)
    return 0


@njit(cache=True, nogil=True)
def windowed_images_kernel(pairs, meta, hpos, n_channels, n_h, plan, bpnts, ppnts, out):
    """Rasterise flat (birth, death) ``pairs`` (P, 2) with ``meta`` (P, 3) = (window,
    channel, homology dim) into ``out`` (n_windows * n_channels * n_h, nb, np): pair i goes
    to image ``(window * n_channels + channel) * n_h + hpos[dim]`` (skipped when
    ``hpos[dim] < 0``). Returns -1 for a NaN or an infinite birth, else 0."""
    if not _finite_births(pairs):
        return -1
    cdf_b, cdf_p, cdf_b_birth = cdf_scratch(bpnts, ppnts)
    for i in range(pairs.shape[0]):
        h = hpos[meta[i, 2]]
        if h >= 0:
            add_pair_to_image(
                out[(meta[i, 0] * n_channels + meta[i, 1]) * n_h + h],
                pairs[i, 0],
                pairs[i, 1],
                plan,
                bpnts,
                ppnts,
                cdf_b,
                cdf_p,
                cdf_b_birth,
            )
    return 0


def kernel_plan(sigma, n_exp: float, infinite: str, pers_top: float) -> np.ndarray:
    """The kernels' ``plan`` vector (sb, sp, n_exp, clip_infinite, pers_top)."""
    if infinite not in ("drop", "clip"):
        raise InputError(f"infinite must be 'drop' or 'clip', got {infinite!r}")
    sb, sp = kernel_stddevs(sigma)
    return np.array([sb, sp, n_exp, 1.0 if infinite == "clip" else 0.0, pers_top])


def rasterize(
    points_bp: np.ndarray,
    image_index: np.ndarray,
    n_images: int,
    grid: ImageGrid,
    sigma=1.0,
    weight: str = "persistence",
    weight_params: dict | None = None,
) -> np.ndarray:
    """Images (n_images, nb, np) of birth/persistence points, point ``i`` into ``image_index[i]``."""
    sb, sp = kernel_stddevs(sigma)
    out = np.zeros((n_images,) + grid.resolution, dtype=np.float64)
    if points_bp.shape[0] == 0:
        return out
    w = np.ascontiguousarray(point_weights(points_bp[:, 1], weight, weight_params), dtype=np.float64)
    accumulate_images(
        np.ascontiguousarray(points_bp, dtype=np.float64),
        w,
        np.ascontiguousarray(image_index, dtype=np.int64),
        grid.bpnts,
        grid.ppnts,
        sb,
        sp,
        out,
    )
    return out


@memoised_when_hashable(maxsize=256)
def _image_setup(birth_range, pers_range, pixel_size, sigma, weight, weight_params, infinite):
    """(grid, kernel plan or None for a weight other than 'persistence'), validated; set up
    once per hashable parameter set (tuples, numbers, no weight_params), else per call."""
    grid = image_grid(birth_range, pers_range, pixel_size)
    n_exp = persistence_exponent(weight, weight_params)
    if n_exp is None:
        kernel_stddevs(sigma)
        if infinite not in ("drop", "clip"):
            raise InputError(f"infinite must be 'drop' or 'clip', got {infinite!r}")
        return grid, None
    plan = kernel_plan(sigma, n_exp, infinite, grid.pers_range[1])
    plan.flags.writeable = False  # shared by the cache
    return grid, plan


def persistence_image(
    diagram,
    birth_range,
    pers_range,
    pixel_size,
    sigma=1.0,
    weight: str = "persistence",
    weight_params: dict | None = None,
    infinite: str = "drop",
) -> np.ndarray:
    """Persistence image of one (n, 2) birth/death diagram; shape (n_birth_px, n_pers_px)."""
    grid, plan = _image_setup(birth_range, pers_range, pixel_size, sigma, weight, weight_params, infinite)
    if plan is None:  # other weights: the general path
        bp = birth_persistence(diagram, grid.pers_range[1], infinite)
        return rasterize(bp, np.zeros(bp.shape[0], dtype=np.int64), 1, grid, sigma, weight, weight_params)[0]
    d = np.asarray(diagram, dtype=np.float64)
    if d.size == 0:
        d = np.zeros((0, 2))
    elif d.ndim != 2 or d.shape[1] != 2:
        raise InputError(f"a persistence diagram must have shape (n, 2), got {d.shape}")
    out = np.zeros(grid.resolution)
    if diagram_image_kernel(np.ascontiguousarray(d), plan, grid.bpnts, grid.ppnts, out) < 0:
        raise InputError("persistence diagram has NaN values or infinite births")
    return out


def persistence_exponent(weight: str, weight_params: dict | None) -> float | None:
    """n of the 'persistence' weight p**n (validated), or None for another weight."""
    if weight != "persistence":
        return None
    params = dict(weight_params or {})
    n = float(params.pop("n", 1.0))
    if params:
        raise InputError(f"unknown weight_params for 'persistence': {sorted(params)}")
    return n
