"""Numba FFT kernels vectorised over ``LANES`` independent transforms.

Data for one batch of transforms lives in split real/imaginary buffers of shape
``(n, LANES)``: row = time/frequency index, column = one transform (a channel, or a
(channel, segment) pair). The innermost loops run over the lanes, which LLVM turns into
SIMD code. See :mod:`rfwm.representations.fft_plan` for the stage recurrence.
"""
from __future__ import annotations

import numpy as np
from numba import njit

LANES = 16


@njit(cache=True, nogil=True)
def fft_lanes(ar, ai, br, bi, ur, ui, n, radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im):
    """Forward DFT of the ``LANES`` columns of ``(ar, ai)``.

    ``br, bi`` are scratch buffers of the same shape, ``ur, ui`` are ``(max_radix, LANES)``
    scratch. Returns 0 when the result ended in ``(ar, ai)`` and 1 when in ``(br, bi)``.
    """
    flip = 0
    for st in range(radix.shape[0]):
        if flip == 0:
            sr, si, dr, di = ar, ai, br, bi
        else:
            sr, si, dr, di = br, bi, ar, ai
        p = radix[st]
        l = sub_len[st]
        m = n // (l * p)
        to = tw_off[st]
        if p == 4:
            for k in range(l):
                w1r = tw_re[to + l + k]
                w1i = tw_im[to + l + k]
                w2r = tw_re[to + 2 * l + k]
                w2i = tw_im[to + 2 * l + k]
                w3r = tw_re[to + 3 * l + k]
                w3i = tw_im[to + 3 * l + k]
                for s in range(m):
                    i0 = k * 4 * m + s
                    i1 = i0 + m
                    i2 = i1 + m
                    i3 = i2 + m
                    o0 = k * m + s
                    o1 = o0 + l * m
                    o2 = o1 + l * m
                    o3 = o2 + l * m
                    for ln in range(LANES):
                        x0r = sr[i0, ln]
                        x0i = si[i0, ln]
                        x1r = sr[i1, ln] * w1r - si[i1, ln] * w1i
                        x1i = sr[i1, ln] * w1i + si[i1, ln] * w1r
                        x2r = sr[i2, ln] * w2r - si[i2, ln] * w2i
                        x2i = sr[i2, ln] * w2i + si[i2, ln] * w2r
                        x3r = sr[i3, ln] * w3r - si[i3, ln] * w3i
                        x3i = sr[i3, ln] * w3i + si[i3, ln] * w3r
                        t0r = x0r + x2r
                        t0i = x0i + x2i
                        t1r = x0r - x2r
                        t1i = x0i - x2i
                        t2r = x1r + x3r
                        t2i = x1i + x3i
                        # -i * (x1 - x3)
                        t3r = x1i - x3i
                        t3i = x3r - x1r
                        dr[o0, ln] = t0r + t2r
                        di[o0, ln] = t0i + t2i
                        dr[o1, ln] = t1r + t3r
                        di[o1, ln] = t1i + t3i
                        dr[o2, ln] = t0r - t2r
                        di[o2, ln] = t0i - t2i
                        dr[o3, ln] = t1r - t3r
                        di[o3, ln] = t1i - t3i
        elif p == 2:
            for k in range(l):
                w1r = tw_re[to + l + k]
                w1i = tw_im[to + l + k]
                for s in range(m):
                    i0 = k * 2 * m + s
                    i1 = i0 + m
                    o0 = k * m + s
                    o1 = o0 + l * m
                    for ln in range(LANES):
                        x1r = sr[i1, ln] * w1r - si[i1, ln] * w1i
                        x1i = sr[i1, ln] * w1i + si[i1, ln] * w1r
                        dr[o0, ln] = sr[i0, ln] + x1r
                        di[o0, ln] = si[i0, ln] + x1i
                        dr[o1, ln] = sr[i0, ln] - x1r
                        di[o1, ln] = si[i0, ln] - x1i
        else:
            do = dft_off[st]
            for k in range(l):
                for s in range(m):
                    base = k * p * m + s
                    for q in range(p):
                        wr = tw_re[to + q * l + k]
                        wi = tw_im[to + q * l + k]
                        iq = base + q * m
                        for ln in range(LANES):
                            ur[q, ln] = sr[iq, ln] * wr - si[iq, ln] * wi
                            ui[q, ln] = sr[iq, ln] * wi + si[iq, ln] * wr
                    for r in range(p):
                        o = (k + l * r) * m + s
                        for ln in range(LANES):
                            dr[o, ln] = 0.0
                            di[o, ln] = 0.0
                        for q in range(p):
                            cr = dft_re[do + q * p + r]
                            ci = dft_im[do + q * p + r]
                            for ln in range(LANES):
                                dr[o, ln] += ur[q, ln] * cr - ui[q, ln] * ci
                                di[o, ln] += ur[q, ln] * ci + ui[q, ln] * cr
        flip ^= 1
    return flip


@njit(cache=True, nogil=True)
def spectrogram_kernel(x, win, hop, n_freq, onesided, scale, out,
                       radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im):
    """PSD spectrogram of every row of ``x``.

    x : (C, T) real or complex; win : (L,) float64; out : (C, n_freq, n_seg) float32/64,
    filled with ``|FFT(win * segment)|^2 * scale`` (one-sided bins doubled as in scipy).
    Lanes run over the flattened (channel, segment) pairs.
    """
    n_ch = x.shape[0]
    n = win.shape[0]
    n_seg = out.shape[2]
    n_items = n_ch * n_seg
    ar = np.zeros((n, LANES))
    ai = np.zeros((n, LANES))
    br = np.empty((n, LANES))
    bi = np.empty((n, LANES))
    max_p = 1
    for st in range(radix.shape[0]):
        max_p = max(max_p, radix[st])
    ur = np.empty((max_p, LANES))
    ui = np.empty((max_p, LANES))
    last_doubled = n_freq - 1 if (onesided and n % 2 == 0) else n_freq
    for w0 in range(0, n_items, LANES):
        nl = min(LANES, n_items - w0)
        for ln in range(nl):
            c = (w0 + ln) // n_seg
            t0 = ((w0 + ln) % n_seg) * hop
            for t in range(n):
                v = x[c, t0 + t]
                ar[t, ln] = v.real * win[t]
                ai[t, ln] = v.imag * win[t]
        for ln in range(nl, LANES):
            for t in range(n):
                ar[t, ln] = 0.0
                ai[t, ln] = 0.0
        flip = fft_lanes(ar, ai, br, bi, ur, ui, n, radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im)
        rr = br if flip else ar
        ri = bi if flip else ai
        for ln in range(nl):
            c = (w0 + ln) // n_seg
            s = (w0 + ln) % n_seg
            for k in range(n_freq):
                pw = (rr[k, ln] * rr[k, ln] + ri[k, ln] * ri[k, ln]) * scale
                if onesided and k > 0 and k < last_doubled:
                    pw *= 2.0
                out[c, k, s] = pw


@njit(cache=True, nogil=True)
def streaming_push_kernel(sample, raw, pos, win, n_freq, onesided, scale, seg_ring, seg_slot,
                          radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im):
    """Append ``sample`` (C,) to the doubled raw ring ``raw`` (C, 2L) at ``pos`` and, when a
    full segment is available (``seg_slot >= 0``), write the PSD of the newest segment into
    ``seg_ring[seg_slot]`` (C, n_freq). Returns nothing; the caller tracks positions."""
    n_ch = raw.shape[0]
    n = win.shape[0]
    for c in range(n_ch):
        raw[c, pos] = sample[c]
        raw[c, pos + n] = sample[c]
    if seg_slot < 0:
        return
    start = pos + 1  # the L samples ending at pos are raw[c, pos+1 : pos+1+L]
    ar = np.zeros((n, LANES))
    ai = np.zeros((n, LANES))
    br = np.empty((n, LANES))
    bi = np.empty((n, LANES))
    max_p = 1
    for st in range(radix.shape[0]):
        max_p = max(max_p, radix[st])
    ur = np.empty((max_p, LANES))
    ui = np.empty((max_p, LANES))
    last_doubled = n_freq - 1 if (onesided and n % 2 == 0) else n_freq
    for c0 in range(0, n_ch, LANES):
        nl = min(LANES, n_ch - c0)
        for ln in range(nl):
            for t in range(n):
                v = raw[c0 + ln, start + t]
                ar[t, ln] = v.real * win[t]
                ai[t, ln] = v.imag * win[t]
        for ln in range(nl, LANES):
            for t in range(n):
                ar[t, ln] = 0.0
                ai[t, ln] = 0.0
        flip = fft_lanes(ar, ai, br, bi, ur, ui, n, radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im)
        rr = br if flip else ar
        ri = bi if flip else ai
        for ln in range(nl):
            for k in range(n_freq):
                pw = (rr[k, ln] * rr[k, ln] + ri[k, ln] * ri[k, ln]) * scale
                if onesided and k > 0 and k < last_doubled:
                    pw *= 2.0
                seg_ring[seg_slot, c0 + ln, k] = pw


@njit(cache=True, nogil=True)
def gather_window_kernel(seg_ring, first_start, hop, out):
    """out[c, k, j] = seg_ring[(first_start + j*hop) % R, c, k] for the window's segments."""
    n_ring = seg_ring.shape[0]
    n_ch = seg_ring.shape[1]
    n_freq = seg_ring.shape[2]
    n_seg = out.shape[2]
    slots = np.empty(n_seg, dtype=np.int64)
    for j in range(n_seg):
        slots[j] = (first_start + j * hop) % n_ring
    for c in range(n_ch):
        for k in range(n_freq):
            for j in range(n_seg):
                out[c, k, j] = seg_ring[slots[j], c, k]
