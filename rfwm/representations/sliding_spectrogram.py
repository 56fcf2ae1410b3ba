"""Spectrograms of every sliding window of a series, each segment transformed once.

Window ``w`` of ``x`` (..., T) covers samples ``[w*stride, w*stride + window_length)``, and
its segment ``j`` starts at ``w*stride + j*hop``. Those starts are all multiples of
``g = gcd(stride, hop)``, so one :func:`rfwm.spectrogram` of the series with hop ``g``
computes every segment that any window needs, once; each window's image is then a gather
of ``n_seg`` of its columns. With ``stride = 1`` and ``hop = L//2`` (the CLI's defaults)
a window costs one new segment instead of ``n_seg``. When the windows share few segments
(``g`` small against ``stride``) every window is transformed on its own instead.

Either way the result is bit-for-bit ``spectrogram(x[..., w*stride : w*stride +
window_length], L, hop, window)`` per window: every segment's power is the same
arithmetic wherever it sits in a call, and the optional channel mean adds the channels in
the same order as averaging each window's image.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numba import njit

from rfwm.infra.errors import InputError
from rfwm.representations.persistence import _as_int
from rfwm.representations.spectrogram import _check_params, spectrogram

_CHUNK_BYTES = 16 << 20  # segment powers held at once (before the channel mean)
_ROW_BLOCK = 256  # segment rows kept in cache while every window of a chunk is written


@njit(cache=True, nogil=True, inline="always")
def _gather_rows(segs, base, seg_stride, out_w, r0, r1, n_seg):
    """out_w[r, j] = segs[r, base + j * seg_stride] for rows r0..r1. Called with a literal
    ``n_seg`` and inlined, so LLVM unrolls ``j`` (a run-time count: 2x slower)."""
    for r in range(r0, r1):
        row = segs[r]
        o = out_w[r]
        for j in range(n_seg):
            o[j] = row[base + j * seg_stride]


@njit(cache=True, nogil=True)
def gather_windows_kernel(segs, col_stride, seg_stride, out):
    """out[w, r, j] = segs[r, w * col_stride + j * seg_stride]: segs (R, N) -> out (W, R, n_seg).

    Blocked over rows: a block of segment rows stays in cache while each window's part of
    ``out`` for those rows is written (a window-by-window pass reads every window's entries
    from all R rows and misses the cache on nearly every one)."""
    n_rows = segs.shape[0]
    n_win, _, n_seg = out.shape
    for r0 in range(0, n_rows, _ROW_BLOCK):
        r1 = min(n_rows, r0 + _ROW_BLOCK)
        for w in range(n_win):
            base = w * col_stride
            if n_seg == 1:
                _gather_rows(segs, base, seg_stride, out[w], r0, r1, 1)
            elif n_seg == 2:
                _gather_rows(segs, base, seg_stride, out[w], r0, r1, 2)
            elif n_seg == 3:
                _gather_rows(segs, base, seg_stride, out[w], r0, r1, 3)
            elif n_seg == 4:
                _gather_rows(segs, base, seg_stride, out[w], r0, r1, 4)
            elif n_seg == 5:
                _gather_rows(segs, base, seg_stride, out[w], r0, r1, 5)
            else:
                _gather_rows(segs, base, seg_stride, out[w], r0, r1, n_seg)


def _channel_mean(s: np.ndarray, n_lead: int, keep_leading: int | None) -> np.ndarray:
    """Average power (..., n_freq, n) over the leading axes after the first ``keep_leading``."""
    if keep_leading is None or n_lead <= keep_leading:
        return s
    kept = s.shape[:keep_leading]
    return s.reshape(kept + (-1,) + s.shape[-2:]).mean(axis=keep_leading)


def sliding_spectrograms(
    x,
    window_length: int,
    segment_length: int,
    hop: int | None = None,
    stride: int = 1,
    window="hann",
    keep_leading: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> np.ndarray:
    """Spectrogram of every sliding window of ``x`` along its last axis.

    Parameters
    ----------
    x : array (..., T), real or complex; time on the last axis
    window_length : tau, samples per window
    segment_length, hop, window : as in :func:`rfwm.spectrogram` (default hop ``L // 2``)
    stride : samples between consecutive windows
    keep_leading : ``None`` keeps every channel; ``k`` averages the power over every leading
        axis after the first ``k`` (``0``: over all channels; ``1``: per entry of the first
        axis, e.g. per AP site of a (3, 8, 16, T) CSI series)
    progress : called with the number of windows finished after each chunk of windows

    Returns
    -------
    (n_windows, *kept leading axes, n_freq, n_segments), ``n_windows = (T - tau)//stride + 1``,
    in the dtype :func:`rfwm.spectrogram` returns; window ``w`` equals
    ``spectrogram(x[..., w*stride : w*stride + tau], L, hop, window)`` (then averaged).
    """
    x = np.asarray(x)
    if x.ndim == 0:
        raise InputError("sliding_spectrograms input must have at least one (time) axis, got a scalar")
    tau = _as_int("window_length", window_length, 1)
    stride = _as_int("stride", stride, 1)
    if keep_leading is not None and (
        isinstance(keep_leading, bool)
        or not isinstance(keep_leading, (int, np.integer))
        or not 0 <= keep_leading < x.ndim
    ):
        raise InputError(f"keep_leading must be None or in 0..{x.ndim - 1}, got {keep_leading!r}")
    n_time = x.shape[-1]
    if n_time < tau:
        raise InputError(
            f"too few samples: window_length={tau} needs at least {tau} samples on the last axis, got {n_time}"
        )
    if isinstance(segment_length, (int, np.integer)) and not isinstance(segment_length, bool) and segment_length > tau:
        raise InputError(f"segment_length {segment_length} must not exceed window_length {tau}")
    seg, h = _check_params(tau, segment_length, hop)
    n_win = (n_time - tau) // stride + 1
    n_seg = (tau - seg) // h + 1
    g = math.gcd(stride, h)
    n_shared = ((n_win - 1) * stride + (n_seg - 1) * h) // g + 1
    n_lead = x.ndim - 1
    first = _channel_mean(spectrogram(x[..., :tau], seg, h, window), n_lead, keep_leading)
    out = np.empty((n_win,) + first.shape, dtype=first.dtype)
    out[0] = first
    if progress is not None:
        progress(1)
    if n_shared >= n_win * n_seg:  # windows share too few segments: one call each
        for w in range(1, n_win):
            out[w] = _channel_mean(
                spectrogram(x[..., w * stride : w * stride + tau], seg, h, window), n_lead, keep_leading
            )
            if progress is not None and (w % 64 == 0 or w == n_win - 1):
                progress(w + 1)
        return out
    n_channels = int(np.prod(x.shape[:-1], dtype=np.int64))
    per_segment = n_channels * first.shape[-2] * first.dtype.itemsize
    chunk = max(1, (_CHUNK_BYTES // per_segment - (n_seg - 1) * h // g) * g // stride)
    rows = out.reshape(n_win, -1, n_seg)  # (windows, kept channels x n_freq, n_seg), a view
    for w0 in range(1, n_win, chunk):
        w1 = min(n_win, w0 + chunk)
        span = x[..., w0 * stride : (w1 - 1) * stride + tau]
        segs = _channel_mean(spectrogram(span, seg, g, window), n_lead, keep_leading)
        gather_windows_kernel(segs.reshape(-1, segs.shape[-1]), stride // g, h // g, rows[w0:w1])
        if progress is not None:
            progress(w1)
    return out
