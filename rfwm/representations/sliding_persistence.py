"""Batched persistence over all sliding windows of a series (one numba call for the diagrams).

Window ``w`` of a series (T,) covers samples ``[w*stride, w*stride + window_length)``; it
is delay-embedded into ``window_length - (dim-1)*delay`` points of R^dim and its H0/H1
diagrams are computed exactly as :func:`rfwm.persistence_diagrams` would on
``delay_embedding(window, dim, delay)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rfwm.infra.errors import InputError
from rfwm.representations import _rips_kernels as RK
from rfwm.representations.persistence import _as_int, _threshold_arg
from rfwm.representations.persistence_image import (
    add_pair_to_image,
    birth_persistence,
    cdf_scratch,
    image_grid,
    kernel_plan,
    persistence_exponent,
    rasterize,
    windowed_images_kernel,
)


@njit(cache=True, nogil=True)
def _windowed_diagram_kernel(series, window_length, dim, delay, stride, threshold, maxdim):
    """series (C, T) float64 -> flat pairs (P, 2), and per pair its (window, channel, hom dim)."""
    n_ch, n_t = series.shape
    n_win = (n_t - window_length) // stride + 1
    n_pts = window_length - (dim - 1) * delay
    pairs = np.empty((256, 2), dtype=np.float64)
    meta = np.empty((256, 3), dtype=np.int64)
    used = 0
    for w in range(n_win):
        for c in range(n_ch):
            dist = RK.embedding_distances_f32(series[c], w * stride, n_pts, dim, delay)
            h0, h1 = RK.rips_diagrams(dist, threshold, maxdim)
            need = used + h0.shape[0] + h1.shape[0]
            if need > pairs.shape[0]:
                cap = 2 * need
                p2 = np.empty((cap, 2), dtype=np.float64)
                m2 = np.empty((cap, 3), dtype=np.int64)
                p2[:used] = pairs[:used]
                m2[:used] = meta[:used]
                pairs, meta = p2, m2
            for hdim in range(2):
                h = h0 if hdim == 0 else h1
                for i in range(h.shape[0]):
                    pairs[used, 0] = h[i, 0]
                    pairs[used, 1] = h[i, 1]
                    meta[used, 0] = w
                    meta[used, 1] = c
                    meta[used, 2] = hdim
                    used += 1
    return pairs[:used].copy(), meta[:used].copy()


@njit(cache=True, nogil=True)
def _windowed_images_fused(series, window_length, dim, delay, stride, threshold, hpos, n_h, plan, bpnts, ppnts, out):
    """Diagrams and 'persistence'-weighted images of every (window, channel) in one pass,
    without collecting the diagrams: series (C, T) float64 -> out (n_windows * C * n_h,
    nb, np), image ``(window * C + channel) * n_h + hpos[dim]`` (dims with hpos < 0 are
    skipped)."""
    n_ch, n_t = series.shape
    n_win = (n_t - window_length) // stride + 1
    n_pts = window_length - (dim - 1) * delay
    maxdim = 1 if hpos[1] >= 0 else 0
    cdf_b, cdf_p, cdf_b_birth = cdf_scratch(bpnts, ppnts)
    for w in range(n_win):
        for c in range(n_ch):
            dist = RK.embedding_distances_f32(series[c], w * stride, n_pts, dim, delay)
            h0, h1 = RK.rips_diagrams(dist, threshold, maxdim)
            for hdim in range(maxdim + 1):
                if hpos[hdim] < 0:
                    continue
                h = h0 if hdim == 0 else h1
                img = out[(w * n_ch + c) * n_h + hpos[hdim]]
                for i in range(h.shape[0]):
                    add_pair_to_image(img, h[i, 0], h[i, 1], plan, bpnts, ppnts, cdf_b, cdf_p, cdf_b_birth)


def _homology_positions(homology) -> tuple[tuple[int, ...], np.ndarray]:
    homology = tuple(int(h) for h in homology)
    if not homology or any(h not in (0, 1) for h in homology) or len(set(homology)) != len(homology):
        raise InputError(f"homology must list distinct dimensions from {{0, 1}}, got {homology}")
    hpos = np.full(2, -1, dtype=np.int64)
    for i, h in enumerate(homology):
        hpos[h] = i
    return homology, hpos


def _series_2d(series, window_length, dim, delay, stride):
    x = np.asarray(series)
    if x.ndim not in (1, 2):
        raise InputError(f"series must be (T,) or (T, C), got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x):
        raise InputError(f"series must be real numeric, got dtype {x.dtype}")
    if x.size == 0:
        raise InputError("series is empty")
    if not np.all(np.isfinite(x)):
        raise InputError("series contains NaN/Inf")
    window_length = _as_int("window_length", window_length, 1)
    dim = _as_int("dim", dim, 1)
    delay = _as_int("delay", delay, 1)
    stride = _as_int("stride", stride, 1)
    if window_length - (dim - 1) * delay < 1:
        raise InputError(
            f"window_length={window_length} is too short for dim={dim}, delay={delay} "
            f"(needs at least {(dim - 1) * delay + 1})"
        )
    if x.shape[0] < window_length:
        raise InputError(f"series has {x.shape[0]} samples, fewer than one window of {window_length}")
    cs = np.ascontiguousarray((x[:, None] if x.ndim == 1 else x).T, dtype=np.float64)
    return cs, window_length, dim, delay, stride, x.ndim == 1


class WindowedDiagrams:
    """Diagrams of every (window, channel) as flat ``pairs`` (P, 2) and ``meta`` (P, 3) =
    (window, channel, homology dim); ``n_windows``, ``n_channels`` give the layout."""

    def __init__(self, pairs, meta, n_windows, n_channels, scalar_series):
        self.pairs, self.meta = pairs, meta
        self.n_windows, self.n_channels, self.scalar_series = n_windows, n_channels, scalar_series

    def diagram(self, window: int, channel: int = 0, hom_dim: int = 1) -> np.ndarray:
        m = (self.meta[:, 0] == window) & (self.meta[:, 1] == channel) & (self.meta[:, 2] == hom_dim)
        d = self.pairs[m]
        return d[np.lexsort((d[:, 1], d[:, 0]))] if d.shape[0] > 1 else d


def windowed_diagrams(
    series, window_length: int, dim: int, delay: int = 1, stride: int = 1, maxdim: int = 1, threshold=None
) -> WindowedDiagrams:
    """H0/H1 diagrams of the delay embedding of every sliding window (and channel)."""
    cs, window_length, dim, delay, stride, scalar = _series_2d(series, window_length, dim, delay, stride)
    if maxdim not in (0, 1):
        raise InputError(f"maxdim must be 0 or 1, got {maxdim!r}")
    pairs, meta = _windowed_diagram_kernel(
        cs, window_length, dim, delay, stride, _threshold_arg(threshold), int(maxdim)
    )
    n_win = (cs.shape[1] - window_length) // stride + 1
    return WindowedDiagrams(pairs, meta, n_win, cs.shape[0], scalar)


def images_from_diagrams(
    wd: WindowedDiagrams,
    homology,
    birth_range,
    pers_range,
    pixel_size,
    sigma=1.0,
    weight="persistence",
    weight_params=None,
    infinite="drop",
) -> np.ndarray:
    """Rasterise a :class:`WindowedDiagrams`: (n_windows, [C,] len(homology), nb, np)."""
    homology, hpos = _homology_positions(homology)
    grid = image_grid(birth_range, pers_range, pixel_size)
    n_h = len(homology)
    shape = (wd.n_windows,) + (() if wd.scalar_series else (wd.n_channels,)) + (n_h,) + grid.resolution
    n_exp = persistence_exponent(weight, weight_params)
    if n_exp is not None:  # the 'persistence' weight: one numba call does everything
        plan = kernel_plan(sigma, n_exp, infinite, grid.pers_range[1])
        out = np.zeros((wd.n_windows * wd.n_channels * n_h,) + grid.resolution)
        if windowed_images_kernel(wd.pairs, wd.meta, hpos, wd.n_channels, n_h, plan, grid.bpnts, grid.ppnts, out) < 0:
            raise InputError("persistence diagram has NaN values or infinite births")
        return out.reshape(shape)
    keep = hpos[wd.meta[:, 2]] >= 0
    meta = wd.meta[keep]
    bp = birth_persistence(wd.pairs[keep], grid.pers_range[1], infinite)
    if infinite == "drop":
        meta = meta[np.isfinite(wd.pairs[keep][:, 1])]
    image_index = (meta[:, 0] * wd.n_channels + meta[:, 1]) * n_h + hpos[meta[:, 2]]
    imgs = rasterize(bp, image_index, wd.n_windows * wd.n_channels * n_h, grid, sigma, weight, weight_params)
    return imgs.reshape(shape)


def persistence_images(
    series,
    window_length: int,
    dim: int,
    delay: int = 1,
    *,
    birth_range,
    pers_range,
    pixel_size,
    sigma=1.0,
    weight="persistence",
    weight_params=None,
    homology=(1,),
    stride: int = 1,
    infinite="drop",
    threshold=None,
) -> np.ndarray:
    """Persistence images of every sliding window of ``series`` (T,) or (T, C).

    Returns (n_windows, len(homology), nb, np) for a (T,) series and
    (n_windows, C, len(homology), nb, np) for (T, C); each image equals
    ``persistence_image(persistence_diagrams(delay_embedding(window, dim, delay))[h], ...)``.
    """
    homology, hpos = _homology_positions(homology)
    n_exp = persistence_exponent(weight, weight_params)
    if n_exp is None:  # other weights: diagrams first, then the general rasteriser
        wd = windowed_diagrams(series, window_length, dim, delay, stride, maxdim=max(homology), threshold=threshold)
        return images_from_diagrams(
            wd, homology, birth_range, pers_range, pixel_size, sigma, weight, weight_params, infinite
        )
    cs, window_length, dim, delay, stride, scalar = _series_2d(series, window_length, dim, delay, stride)
    grid = image_grid(birth_range, pers_range, pixel_size)
    plan = kernel_plan(sigma, n_exp, infinite, grid.pers_range[1])
    n_win = (cs.shape[1] - window_length) // stride + 1
    n_ch, n_h = cs.shape[0], len(homology)
    out = np.zeros((n_win * n_ch * n_h,) + grid.resolution)
    _windowed_images_fused(
        cs, window_length, dim, delay, stride, _threshold_arg(threshold), hpos, n_h, plan, grid.bpnts, grid.ppnts, out
    )
    return out.reshape((n_win,) + (() if scalar else (n_ch,)) + (n_h,) + grid.resolution)


def fit_image_ranges(wd: WindowedDiagrams, homology, pixels: int):
    """Square ranges covering every finite (birth, persistence) point, ``pixels`` per side.

    Returns ``(birth_range, pers_range, pixel_size)`` with both ranges of the same width so
    the image is ``pixels x pixels``. An H0-only birth range (all births 0) is centred on 0.
    """
    pixels = _as_int("pixels", pixels, 1)
    sel = np.isin(wd.meta[:, 2], np.asarray(tuple(homology), dtype=np.int64)) & np.isfinite(wd.pairs[:, 1])
    d = wd.pairs[sel]
    if d.shape[0] == 0:
        return (0.0, 1.0), (0.0, 1.0), 1.0 / pixels
    b = d[:, 0]
    p = d[:, 1] - d[:, 0]
    b_lo, b_hi = float(b.min()), float(b.max())
    p_hi = float(p.max())
    width = max(b_hi - b_lo, p_hi, 1e-9) * (1.0 + 1e-9)
    b_mid = 0.5 * (b_lo + b_hi)
    pixel = width / pixels
    # a hair wider than pixels*pixel so that int(width / pixel) == pixels despite rounding
    span = pixel * (pixels + 1e-6)
    return (b_mid - span / 2, b_mid + span / 2), (0.0, span), pixel


class StreamingPersistenceImages:
    """Persistence images of the newest window of a (T, C) real series, one sample per push.

    ``push(sample)`` appends one sample (C,) and returns the images of the last
    ``window_length`` samples, shape ``(C, len(homology), nb, np)``, equal to
    ``persistence_images(window, window_length, dim, delay, ...)[0]`` on that window
    ('persistence' weight). Before ``window_length`` samples have arrived, the window is
    completed by repeating the first sample (edge padding), so every push returns images.
    The grid, kernel plan and buffers are prepared once: a push is one numba call.
    """

    def __init__(
        self,
        n_channels: int,
        window_length: int,
        dim: int,
        delay: int = 1,
        *,
        birth_range,
        pers_range,
        pixel_size,
        sigma=1.0,
        weight_params=None,
        homology=(0, 1),
        infinite="drop",
        threshold=None,
    ):
        self.n_channels = _as_int("n_channels", n_channels, 1)
        self.window_length = _as_int("window_length", window_length, 1)
        self.dim, self.delay = _as_int("dim", dim, 1), _as_int("delay", delay, 1)
        if self.window_length - (self.dim - 1) * self.delay < 1:
            raise InputError(
                f"window_length={self.window_length} is too short for dim={self.dim}, delay={self.delay} "
                f"(needs at least {(self.dim - 1) * self.delay + 1})"
            )
        self.homology, self._hpos = _homology_positions(homology)
        self._grid = image_grid(birth_range, pers_range, pixel_size)
        self._plan = kernel_plan(
            sigma, persistence_exponent("persistence", weight_params), infinite, self._grid.pers_range[1]
        )
        self._threshold = _threshold_arg(threshold)
        self._series = np.zeros((self.n_channels, self.window_length))
        self._out = np.zeros((self.n_channels * len(self.homology),) + self._grid.resolution)
        self.n_pushed = 0

    @property
    def output_shape(self) -> tuple[int, ...]:
        return (self.n_channels, len(self.homology)) + self._grid.resolution

    def reset(self) -> None:
        self.n_pushed = 0

    def push(self, sample) -> np.ndarray:
        x = np.asarray(sample, dtype=np.float64).reshape(-1)
        if x.shape[0] != self.n_channels:
            raise InputError(f"sample must have {self.n_channels} channels, got shape {np.shape(sample)}")
        if not np.all(np.isfinite(x)):
            raise InputError("sample contains NaN/Inf")
        if self.n_pushed == 0:
            self._series[:] = x[:, None]
        else:
            self._series[:, :-1] = self._series[:, 1:]
            self._series[:, -1] = x
        self.n_pushed += 1
        self._out[:] = 0.0
        _windowed_images_fused(
            self._series,
            self.window_length,
            self.dim,
            self.delay,
            1,
            self._threshold,
            self._hpos,
            len(self.homology),
            self._plan,
            self._grid.bpnts,
            self._grid.ppnts,
            self._out,
        )
        return self._out.reshape(self.output_shape).copy()
