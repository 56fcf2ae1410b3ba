"""Sliding-DFT kernels for :class:`rfwm.StreamingSpectrogram`.

The unwindowed DFT of the newest L samples of every channel, ``X_t[k] = sum_n x[t-L+1+n]
exp(-2 pi i k n / L)``, follows one new sample in O(L):

    X_t[k] = (X_{t-1}[k] + x[t] - x[t-L]) * exp(+2 pi i k / L).

A cosine-sum window (periodic Hann, Hamming, Blackman, ...) is a circular convolution of
a few taps in the frequency domain, ``DFT(w x)[k] = sum_m a_m X[k - m]`` with
``a = DFT(w) / L``, so the windowed segment's PSD costs O(L) per channel too instead of an
O(L log L) FFT. The caller re-anchors ``X`` with an exact FFT every few pushes, which keeps
the rounding drift of the recursion at a few ulp of the spectrum's peak.

The state is stored transposed and padded, ``xr, xi`` (P + L + P, C) with ``X[k]`` of
channel c at ``[P + k, c]`` and the circular neighbours copied into the pads, so every inner
loop runs over the channels (SIMD) and the tap sums need no index wrapping. The newest
segment's powers are computed the same way, into a (n_freq, C) scratch, and then transposed
once into their slot of ``seg_ring`` (R, C, n_freq), in the output dtype: the layout of the
FFT path's ring, from which :func:`rfwm.representations._fft_kernels.gather_window_kernel`
interleaves a window with vector stores. (Gathering the window from a (R, n_freq, C) ring
instead would transpose all its segments on every push: 33 us against 10 + 12 us for 384
channels, 3 segments.)
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _refresh_pads(xr, xi, n, pad):
    n_ch = xr.shape[1]
    for j in range(pad):
        for c in range(n_ch):
            xr[j, c] = xr[n + j, c]  # row j holds X[j - pad] = X[L - pad + j]
            xi[j, c] = xi[n + j, c]
            xr[pad + n + j, c] = xr[pad + j, c]  # row pad + L + j holds X[L + j] = X[j]
            xi[pad + n + j, c] = xi[pad + j, c]


@njit(cache=True, nogil=True)
def _segment_power(xr, xi, pad, tap_off, tap_a, bin_scale, out):
    """out[k, c] = |sum_m a_m X[k - m]|^2 * bin_scale[k] (n_freq, C)."""
    n_ch = xr.shape[1]
    n_taps = tap_off.shape[0]
    for k in range(out.shape[0]):
        sk = bin_scale[k]
        if n_taps == 3:  # Hann, Hamming: one fused pass
            r0, r1, r2 = k + pad - tap_off[0], k + pad - tap_off[1], k + pad - tap_off[2]
            a0, a1, a2 = tap_a[0], tap_a[1], tap_a[2]
            for c in range(n_ch):
                yr = a0 * xr[r0, c] + a1 * xr[r1, c] + a2 * xr[r2, c]
                yi = a0 * xi[r0, c] + a1 * xi[r1, c] + a2 * xi[r2, c]
                out[k, c] = (yr * yr + yi * yi) * sk
        else:
            for c in range(n_ch):
                yr = 0.0
                yi = 0.0
                for m in range(n_taps):
                    r = k + pad - tap_off[m]
                    yr += tap_a[m] * xr[r, c]
                    yi += tap_a[m] * xi[r, c]
                out[k, c] = (yr * yr + yi * yi) * sk


@njit(cache=True, nogil=True)
def _transpose_powers(pw, slot):
    """slot[c, k] = pw[k, c]: (n_freq, C) -> (C, n_freq). The loop writes the (cold) ring
    slot in order and reads the (hot) scratch with a stride: 1.5-2x faster than the reverse."""
    for c in range(slot.shape[0]):
        for k in range(slot.shape[1]):
            slot[c, k] = pw[k, c]


@njit(cache=True, nogil=True)
def sliding_push_kernel(
    sample,
    raw,
    pos,
    xr,
    xi,
    pad,
    rot_re,
    rot_im,
    slide,
    tap_off,
    tap_a,
    bin_scale,
    seg_ring,
    seg_slot,
    d_scratch,
    pw_scratch,
):
    """Append ``sample`` (C,) to the doubled raw ring ``raw`` (C, 2L) at ``pos``; with
    ``slide`` advance the DFT state by it and write the newest segment's windowed PSD to
    ``seg_ring[seg_slot]`` (C, n_freq). ``d_scratch`` is (2, C) float64, ``pw_scratch``
    (n_freq, C) in the ring's dtype. Returns -1 (and changes nothing) when the sample is not
    finite, else 0."""
    n_ch = raw.shape[0]
    n = rot_re.shape[0]
    for c in range(n_ch):
        v = sample[c]
        if not (np.isfinite(v.real) and np.isfinite(v.imag)):
            return -1
    for c in range(n_ch):
        old = raw[c, pos]  # x[t - L] (the ring is doubled: pos + L holds it too)
        raw[c, pos] = sample[c]
        raw[c, pos + n] = sample[c]
        d_scratch[0, c] = np.float64(sample[c].real) - np.float64(old.real)  # in float64, also for complex64
        d_scratch[1, c] = np.float64(sample[c].imag) - np.float64(old.imag)
    if not slide:
        return 0
    dr = d_scratch[0]
    di = d_scratch[1]
    for k in range(n):
        wr = rot_re[k]
        wi = rot_im[k]
        row_r = xr[pad + k]
        row_i = xi[pad + k]
        for c in range(n_ch):
            ar = row_r[c] + dr[c]
            ai = row_i[c] + di[c]
            row_r[c] = ar * wr - ai * wi
            row_i[c] = ar * wi + ai * wr
    _refresh_pads(xr, xi, n, pad)
    if seg_slot >= 0:
        _segment_power(xr, xi, pad, tap_off, tap_a, bin_scale, pw_scratch)
        _transpose_powers(pw_scratch, seg_ring[seg_slot])
    return 0


@njit(cache=True, nogil=True)
def anchored_power_kernel(spec, xr, xi, pad, tap_off, tap_a, bin_scale, seg_ring, seg_slot, pw_scratch):
    """Set the DFT state to the exact ``spec`` (C, L) complex128 and write its windowed PSD
    to ``seg_ring[seg_slot]`` (C, n_freq)."""
    for c in range(spec.shape[0]):
        for k in range(spec.shape[1]):
            xr[pad + k, c] = spec[c, k].real
            xi[pad + k, c] = spec[c, k].imag
    _refresh_pads(xr, xi, spec.shape[1], pad)
    _segment_power(xr, xi, pad, tap_off, tap_a, bin_scale, pw_scratch)
    _transpose_powers(pw_scratch, seg_ring[seg_slot])


def cosine_sum_taps(win: np.ndarray, max_taps: int = 7) -> tuple[np.ndarray, np.ndarray] | None:
    """The frequency-domain taps ``(offsets m, coefficients a_m)`` of a window that is a
    sum of at most ``max_taps`` harmonics of 2 pi n / L (a periodic cosine-sum window), or
    None for any other window. ``DFT(w x)[k] = sum_m a_m X[k - m]``."""
    n = win.shape[0]
    spec = np.fft.fft(win) / n
    mag = np.abs(spec)
    if mag.max() == 0:
        return None
    significant = mag > 1e-12 * mag.max()
    keep = np.nonzero(significant)[0]
    if keep.size > max_taps or np.abs(spec[keep].imag).max() > 1e-13 * mag.max():
        return None  # not a short cosine sum (only real taps are supported)
    approx = np.fft.ifft(np.where(significant, spec, 0) * n)
    if not np.allclose(approx.real, win, rtol=0, atol=1e-13 * np.abs(win).max()):
        return None
    offsets = np.where(keep > n // 2, keep - n, keep).astype(np.int64)
    return offsets, np.ascontiguousarray(spec[keep].real)
