"""Numba FFT kernels vectorised over ``LANES`` independent transforms.

Data for one batch of transforms lives in flat split real/imaginary buffers of length
``n * LANES``: element ``row * LANES + lane`` holds time/frequency index ``row`` of
transform ``lane`` (a channel). See :mod:`rfwm.representations.fft_plan` for the stage
recurrence.

Each radix stage is its own function whose innermost loop runs over the contiguous
``(sub-transform offset s, lane)`` block of one butterfly row: for a fixed twiddle index
``k`` the ``m * LANES`` elements of every butterfly input (and output) are adjacent. That
one long unit-stride loop is what LLVM vectorises, but only when the distances between
the ``p`` input streams (``m * LANES``) and the output streams (``l * m * LANES``) are
compile-time constants: then all reads of a buffer form one group and the runtime alias
checks are few; with runtime strides LLVM gives up (too many checks) and the code is ~3x
slower. :func:`_common_length_fft` therefore runs the stages of the common lengths
(8 * 2^k up to 256, and 96, 160, 192, 200) as fixed call sequences with literal
``(l, m)``, which LLVM inlines and specialises; other lengths loop over the plan with
runtime strides (several times slower). The literal cases cost compile time, once per
install (numba caches the machine code). A runtime dispatch on ``(l, m)`` inside the
stage loop would cost ~0.4 us per transform, so the sequences are fixed per length.

A segment's transform starts from the channel block transposed once (two 8-lane halves)
in the input's own precision (float32 holds complex64 samples exactly, and the smaller
block leaves the L1 cache to the FFT buffers; the window product is float64 either way):
a leading radix-8 stage applies the window as it loads (its twiddles are all 1, so it
multiplies by none), and the powers are computed lane-major in one vectorised loop before
they are scattered into the (C, n_freq, n_seg) output; for L = 64 the last radix-8 stage
writes the powers itself (:func:`_radix8_power`, one pass less). All of it is the plain
float64 transform of each windowed segment, except that the hot helpers let LLVM fuse
``a * b + c`` into one FMA (``fastmath={"contract"}``, nothing else of fast-math: 5-8 %
at L = 64; the results move by rounding only, ~1e-13 relative in float64, and the batch
and streaming paths share these helpers, so they still agree bit for bit).

What LLVM vectorises here (measured on the compiled kernels):

* numba compiles with the loop vectoriser only (no SLP): a short loop with a literal trip
  count is fully unrolled first and then stays scalar, so the work runs in long loops;
* numba's negative-index check on an index with a runtime offset (``a[off + i]``) blocks
  vectorisation: the kernels index views, or check the offsets' sign up front so that
  LLVM can drop the check;
* numba reference-counts every array argument of a call (~16 ns of atomics each): the
  hot helpers are compiled with ``_nrt=False`` (they never allocate; their arrays are
  owned by the caller for the whole call), which took ~0.5 us off every 16-lane
  transform;
* LLVM forms interleaved access groups of at most 8 members: the transposed block is two
  8-lane halves (each transposed with shuffles and vector stores), which the first stage
  reads directly;
* a loop whose trip count LLVM can bound to a few vectors (``range(min(8, n))``) is left
  scalar by its cost model, which does not think 2 vector iterations worth the runtime
  alias checks (visible by counting the vector instructions of every specialisation,
  ``cres.library.get_asm_str()``). The first stage's 8-lane loops therefore read their
  lane counts from a small array (:func:`_half_lanes`), which LLVM cannot bound: 1.3-1.5x
  on the whole spectrogram at L = 32-200 against the bounded loop, bit-identical results;
  ``tests/test_kernel_vectorised.py`` checks the machine code.
"""

from __future__ import annotations

import numpy as np
from numba import njit

LANES = 16
_CONTRACT = {"contract"}  # fast-math flag set of the hot helpers: FMA fusion only (module doc)
_SQRT_HALF = 0.7071067811865476  # sqrt(0.5) rounded to float64
_SQRT3_HALF = 0.8660254037844386  # sin(2 pi / 3)
_COS_2PI_5 = 0.30901699437494745
_COS_4PI_5 = -0.8090169943749475
_SIN_2PI_5 = 0.9510565162951535
_SIN_4PI_5 = 0.5877852522924731


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _radix2(sr, si, dr, di, l, m, tw_re, tw_im, to):
    ml = m * LANES
    lm = l * ml
    for k in range(l):
        w1r = tw_re[to + l + k]
        w1i = tw_im[to + l + k]
        ib = 2 * k * ml
        ob = k * ml
        for j in range(ml):
            yr = sr[ib + ml + j]
            yi = si[ib + ml + j]
            x1r = yr * w1r - yi * w1i
            x1i = yr * w1i + yi * w1r
            x0r = sr[ib + j]
            x0i = si[ib + j]
            dr[ob + j] = x0r + x1r
            di[ob + j] = x0i + x1i
            dr[ob + lm + j] = x0r - x1r
            di[ob + lm + j] = x0i - x1i


@njit(cache=True, nogil=True, inline="always", _nrt=False, fastmath=_CONTRACT)
def _dft4(x0r, x0i, x1r, x1i, x2r, x2i, x3r, x3i):
    """The 4-point DFT of (x0..x3) as (y0r, y0i, ..., y3r, y3i)."""
    t0r = x0r + x2r
    t0i = x0i + x2i
    t1r = x0r - x2r
    t1i = x0i - x2i
    t2r = x1r + x3r
    t2i = x1i + x3i
    t3r = x1i - x3i  # -i * (x1 - x3)
    t3i = x3r - x1r
    return (t0r + t2r, t0i + t2i, t1r + t3r, t1i + t3i, t0r - t2r, t0i - t2i, t1r - t3r, t1i - t3i)


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _radix4(sr, si, dr, di, l, m, tw_re, tw_im, to):
    ml = m * LANES
    lm = l * ml
    for k in range(l):
        w1r = tw_re[to + l + k]
        w1i = tw_im[to + l + k]
        w2r = tw_re[to + 2 * l + k]
        w2i = tw_im[to + 2 * l + k]
        w3r = tw_re[to + 3 * l + k]
        w3i = tw_im[to + 3 * l + k]
        ib = 4 * k * ml
        ob = k * ml
        for j in range(ml):
            x0r = sr[ib + j]
            x0i = si[ib + j]
            yr = sr[ib + ml + j]
            yi = si[ib + ml + j]
            x1r = yr * w1r - yi * w1i
            x1i = yr * w1i + yi * w1r
            yr = sr[ib + 2 * ml + j]
            yi = si[ib + 2 * ml + j]
            x2r = yr * w2r - yi * w2i
            x2i = yr * w2i + yi * w2r
            yr = sr[ib + 3 * ml + j]
            yi = si[ib + 3 * ml + j]
            x3r = yr * w3r - yi * w3i
            x3i = yr * w3i + yi * w3r
            (y0r, y0i, y1r, y1i, y2r, y2i, y3r, y3i) = _dft4(x0r, x0i, x1r, x1i, x2r, x2i, x3r, x3i)
            dr[ob + j] = y0r
            di[ob + j] = y0i
            dr[ob + lm + j] = y1r
            di[ob + lm + j] = y1i
            dr[ob + 2 * lm + j] = y2r
            di[ob + 2 * lm + j] = y2i
            dr[ob + 3 * lm + j] = y3r
            di[ob + 3 * lm + j] = y3i


@njit(cache=True, nogil=True, inline="always", _nrt=False, fastmath=_CONTRACT)
def _dft8(x0r, x0i, x1r, x1i, x2r, x2i, x3r, x3i, x4r, x4i, x5r, x5i, x6r, x6i, x7r, x7i):
    """The 8-point DFT of (x0..x7) as (y0r, y0i, ..., y7r, y7i), split as 2 x 4 (the odd
    half rotated by w8^q = 1, (1-i)/sqrt2, -i, -(1+i)/sqrt2)."""
    h = _SQRT_HALF
    a0r = x0r + x4r
    a0i = x0i + x4i
    b0r = x0r - x4r
    b0i = x0i - x4i
    a1r = x1r + x5r
    a1i = x1i + x5i
    c1r = x1r - x5r
    c1i = x1i - x5i
    a2r = x2r + x6r
    a2i = x2i + x6i
    c2r = x2r - x6r
    c2i = x2i - x6i
    a3r = x3r + x7r
    a3i = x3i + x7i
    c3r = x3r - x7r
    c3i = x3i - x7i
    b1r = (c1r + c1i) * h
    b1i = (c1i - c1r) * h
    b2r = c2i
    b2i = -c2r
    b3r = (c3i - c3r) * h
    b3i = -(c3r + c3i) * h
    (y0r, y0i, y2r, y2i, y4r, y4i, y6r, y6i) = _dft4(a0r, a0i, a1r, a1i, a2r, a2i, a3r, a3i)
    (y1r, y1i, y3r, y3i, y5r, y5i, y7r, y7i) = _dft4(b0r, b0i, b1r, b1i, b2r, b2i, b3r, b3i)
    return (y0r, y0i, y1r, y1i, y2r, y2i, y3r, y3i, y4r, y4i, y5r, y5i, y6r, y6i, y7r, y7i)


@njit(cache=True, nogil=True, inline="always", _nrt=False, fastmath=_CONTRACT)
def _dft8_store(dr, di, o, lm, x0r, x0i, x1r, x1i, x2r, x2i, x3r, x3i, x4r, x4i, x5r, x5i, x6r, x6i, x7r, x7i):
    """:func:`_dft8` into ``d[o + r*lm]``, r = 0..7."""
    (y0r, y0i, y1r, y1i, y2r, y2i, y3r, y3i, y4r, y4i, y5r, y5i, y6r, y6i, y7r, y7i) = _dft8(
        x0r, x0i, x1r, x1i, x2r, x2i, x3r, x3i, x4r, x4i, x5r, x5i, x6r, x6i, x7r, x7i
    )
    dr[o] = y0r
    di[o] = y0i
    dr[o + lm] = y1r
    di[o + lm] = y1i
    dr[o + 2 * lm] = y2r
    di[o + 2 * lm] = y2i
    dr[o + 3 * lm] = y3r
    di[o + 3 * lm] = y3i
    dr[o + 4 * lm] = y4r
    di[o + 4 * lm] = y4i
    dr[o + 5 * lm] = y5r
    di[o + 5 * lm] = y5i
    dr[o + 6 * lm] = y6r
    di[o + 6 * lm] = y6i
    dr[o + 7 * lm] = y7r
    di[o + 7 * lm] = y7i


@njit(cache=True, nogil=True, inline="always", _nrt=False, fastmath=_CONTRACT)
def _dft8_power(pw, bin_scales, o, lm, x0r, x0i, x1r, x1i, x2r, x2i, x3r, x3i, x4r, x4i, x5r, x5i, x6r, x6i, x7r, x7i):
    """``|_dft8|^2 * scale`` into ``pw[o + r*lm]`` (pw's dtype), r = 0..7: the power the
    separate pass of :func:`_store_power` would compute from the stored transform."""
    (y0r, y0i, y1r, y1i, y2r, y2i, y3r, y3i, y4r, y4i, y5r, y5i, y6r, y6i, y7r, y7i) = _dft8(
        x0r, x0i, x1r, x1i, x2r, x2i, x3r, x3i, x4r, x4i, x5r, x5i, x6r, x6i, x7r, x7i
    )
    pw[o] = (y0r * y0r + y0i * y0i) * bin_scales[o]
    pw[o + lm] = (y1r * y1r + y1i * y1i) * bin_scales[o + lm]
    pw[o + 2 * lm] = (y2r * y2r + y2i * y2i) * bin_scales[o + 2 * lm]
    pw[o + 3 * lm] = (y3r * y3r + y3i * y3i) * bin_scales[o + 3 * lm]
    pw[o + 4 * lm] = (y4r * y4r + y4i * y4i) * bin_scales[o + 4 * lm]
    pw[o + 5 * lm] = (y5r * y5r + y5i * y5i) * bin_scales[o + 5 * lm]
    pw[o + 6 * lm] = (y6r * y6r + y6i * y6i) * bin_scales[o + 6 * lm]
    pw[o + 7 * lm] = (y7r * y7r + y7i * y7i) * bin_scales[o + 7 * lm]


@njit(cache=True, nogil=True, _nrt=False, inline="always", fastmath=_CONTRACT)
def _radix8_body(sr, si, dr, di, pw, bin_scales, power, l, m, tw_re, tw_im, to):
    """Radix-8 stage: twiddle the 8 inputs, then :func:`_dft8_store` into ``(dr, di)``, or
    with ``power`` (a constant at each call site) :func:`_dft8_power` into ``pw``."""
    ml = m * LANES
    lm = l * ml
    for k in range(l):
        w1r = tw_re[to + l + k]
        w1i = tw_im[to + l + k]
        w2r = tw_re[to + 2 * l + k]
        w2i = tw_im[to + 2 * l + k]
        w3r = tw_re[to + 3 * l + k]
        w3i = tw_im[to + 3 * l + k]
        w4r = tw_re[to + 4 * l + k]
        w4i = tw_im[to + 4 * l + k]
        w5r = tw_re[to + 5 * l + k]
        w5i = tw_im[to + 5 * l + k]
        w6r = tw_re[to + 6 * l + k]
        w6i = tw_im[to + 6 * l + k]
        w7r = tw_re[to + 7 * l + k]
        w7i = tw_im[to + 7 * l + k]
        ib = 8 * k * ml
        ob = k * ml
        for j in range(ml):
            yr = sr[ib + ml + j]
            yi = si[ib + ml + j]
            x1r = yr * w1r - yi * w1i
            x1i = yr * w1i + yi * w1r
            yr = sr[ib + 2 * ml + j]
            yi = si[ib + 2 * ml + j]
            x2r = yr * w2r - yi * w2i
            x2i = yr * w2i + yi * w2r
            yr = sr[ib + 3 * ml + j]
            yi = si[ib + 3 * ml + j]
            x3r = yr * w3r - yi * w3i
            x3i = yr * w3i + yi * w3r
            yr = sr[ib + 4 * ml + j]
            yi = si[ib + 4 * ml + j]
            x4r = yr * w4r - yi * w4i
            x4i = yr * w4i + yi * w4r
            yr = sr[ib + 5 * ml + j]
            yi = si[ib + 5 * ml + j]
            x5r = yr * w5r - yi * w5i
            x5i = yr * w5i + yi * w5r
            yr = sr[ib + 6 * ml + j]
            yi = si[ib + 6 * ml + j]
            x6r = yr * w6r - yi * w6i
            x6i = yr * w6i + yi * w6r
            yr = sr[ib + 7 * ml + j]
            yi = si[ib + 7 * ml + j]
            x7r = yr * w7r - yi * w7i
            x7i = yr * w7i + yi * w7r
            if power:
                _dft8_power(
                    pw,
                    bin_scales,
                    ob + j,
                    lm,
                    sr[ib + j],
                    si[ib + j],
                    x1r,
                    x1i,
                    x2r,
                    x2i,
                    x3r,
                    x3i,
                    x4r,
                    x4i,
                    x5r,
                    x5i,
                    x6r,
                    x6i,
                    x7r,
                    x7i,
                )
            else:
                _dft8_store(
                    dr,
                    di,
                    ob + j,
                    lm,
                    sr[ib + j],
                    si[ib + j],
                    x1r,
                    x1i,
                    x2r,
                    x2i,
                    x3r,
                    x3i,
                    x4r,
                    x4i,
                    x5r,
                    x5i,
                    x6r,
                    x6i,
                    x7r,
                    x7i,
                )


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _radix8(sr, si, dr, di, l, m, tw_re, tw_im, to):
    """Radix-8 stage into ``(dr, di)``."""
    _radix8_body(sr, si, dr, di, dr, dr, False, l, m, tw_re, tw_im, to)


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _radix8_power(sr, si, pw, bin_scales, l, m, tw_re, tw_im, to):
    """A last radix-8 stage that writes the bins' scaled powers into ``pw`` (one pass less)."""
    _radix8_body(sr, si, sr, si, pw, bin_scales, True, l, m, tw_re, tw_im, to)


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _first8(blk, t0, win, half_lanes, dr, di, m):
    """The first radix-8 stage (l = 1: every twiddle is 1) of the windowed segment that
    starts at row ``t0`` of the transposed block ``blk`` (:func:`_transpose_block`): the
    window pass and the stage in one sweep, for the first ``half_lanes[h]`` lanes of each
    8-lane half h (the others keep their old, finite, outputs, which are discarded).
    ``x * 1 - y * 0`` is ``x`` (up to the sign of a zero, which a power does not see), so
    skipping those twiddles changes no power.

    The loop over a half's lanes runs to a count read from memory (:func:`_half_lanes`):
    with a literal 8 LLVM unrolls it and leaves it scalar (numba runs no SLP vectoriser),
    and with a count it can bound to <= 8 (``min(8, ...)``) its cost model finds 2-vector
    loops not worth their alias checks and leaves them scalar too (the count from memory is
    1.5x faster on the whole spectrogram at L = 64). For m = 1 (L = 8) the scalar loop is
    the faster one, so that case keeps the bound."""
    ml = m * LANES
    m8 = m * _HALF
    for h in range(2):
        hl = min(_HALF, half_lanes[h]) if m == 1 else half_lanes[h]
        if hl <= 0:
            break
        sr = blk[2 * h][t0 * _HALF :]
        si = blk[2 * h + 1][t0 * _HALF :]
        for s in range(m):
            w0 = win[s]
            w1 = win[m + s]
            w2 = win[2 * m + s]
            w3 = win[3 * m + s]
            w4 = win[4 * m + s]
            w5 = win[5 * m + s]
            w6 = win[6 * m + s]
            w7 = win[7 * m + s]
            o = s * LANES + h * _HALF
            for l8 in range(hl):
                i = s * _HALF + l8
                _dft8_store(
                    dr,
                    di,
                    o + l8,
                    ml,
                    sr[i] * w0,
                    si[i] * w0,
                    sr[m8 + i] * w1,
                    si[m8 + i] * w1,
                    sr[2 * m8 + i] * w2,
                    si[2 * m8 + i] * w2,
                    sr[3 * m8 + i] * w3,
                    si[3 * m8 + i] * w3,
                    sr[4 * m8 + i] * w4,
                    si[4 * m8 + i] * w4,
                    sr[5 * m8 + i] * w5,
                    si[5 * m8 + i] * w5,
                    sr[6 * m8 + i] * w6,
                    si[6 * m8 + i] * w6,
                    sr[7 * m8 + i] * w7,
                    si[7 * m8 + i] * w7,
                )


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _radix3(sr, si, dr, di, l, m, tw_re, tw_im, to):
    ml = m * LANES
    lm = l * ml
    h = _SQRT3_HALF
    for k in range(l):
        w1r = tw_re[to + l + k]
        w1i = tw_im[to + l + k]
        w2r = tw_re[to + 2 * l + k]
        w2i = tw_im[to + 2 * l + k]
        ib = 3 * k * ml
        ob = k * ml
        for j in range(ml):
            x0r = sr[ib + j]
            x0i = si[ib + j]
            yr = sr[ib + ml + j]
            yi = si[ib + ml + j]
            x1r = yr * w1r - yi * w1i
            x1i = yr * w1i + yi * w1r
            yr = sr[ib + 2 * ml + j]
            yi = si[ib + 2 * ml + j]
            x2r = yr * w2r - yi * w2i
            x2i = yr * w2i + yi * w2r
            t1r = x1r + x2r
            t1i = x1i + x2i
            t2r = x0r - 0.5 * t1r
            t2i = x0i - 0.5 * t1i
            t3r = h * (x1r - x2r)
            t3i = h * (x1i - x2i)
            dr[ob + j] = x0r + t1r
            di[ob + j] = x0i + t1i
            dr[ob + lm + j] = t2r + t3i
            di[ob + lm + j] = t2i - t3r
            dr[ob + 2 * lm + j] = t2r - t3i
            di[ob + 2 * lm + j] = t2i + t3r


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _radix5(sr, si, dr, di, l, m, tw_re, tw_im, to):
    ml = m * LANES
    lm = l * ml
    c1 = _COS_2PI_5
    c2 = _COS_4PI_5
    s1 = _SIN_2PI_5
    s2 = _SIN_4PI_5
    for k in range(l):
        w1r = tw_re[to + l + k]
        w1i = tw_im[to + l + k]
        w2r = tw_re[to + 2 * l + k]
        w2i = tw_im[to + 2 * l + k]
        w3r = tw_re[to + 3 * l + k]
        w3i = tw_im[to + 3 * l + k]
        w4r = tw_re[to + 4 * l + k]
        w4i = tw_im[to + 4 * l + k]
        ib = 5 * k * ml
        ob = k * ml
        for j in range(ml):
            x0r = sr[ib + j]
            x0i = si[ib + j]
            yr = sr[ib + ml + j]
            yi = si[ib + ml + j]
            x1r = yr * w1r - yi * w1i
            x1i = yr * w1i + yi * w1r
            yr = sr[ib + 2 * ml + j]
            yi = si[ib + 2 * ml + j]
            x2r = yr * w2r - yi * w2i
            x2i = yr * w2i + yi * w2r
            yr = sr[ib + 3 * ml + j]
            yi = si[ib + 3 * ml + j]
            x3r = yr * w3r - yi * w3i
            x3i = yr * w3i + yi * w3r
            yr = sr[ib + 4 * ml + j]
            yi = si[ib + 4 * ml + j]
            x4r = yr * w4r - yi * w4i
            x4i = yr * w4i + yi * w4r
            a1r = x1r + x4r
            a1i = x1i + x4i
            b1r = x1r - x4r
            b1i = x1i - x4i
            a2r = x2r + x3r
            a2i = x2i + x3i
            b2r = x2r - x3r
            b2i = x2i - x3i
            p1r = x0r + c1 * a1r + c2 * a2r
            p1i = x0i + c1 * a1i + c2 * a2i
            q1r = s1 * b1r + s2 * b2r
            q1i = s1 * b1i + s2 * b2i
            p2r = x0r + c2 * a1r + c1 * a2r
            p2i = x0i + c2 * a1i + c1 * a2i
            q2r = s2 * b1r - s1 * b2r
            q2i = s2 * b1i - s1 * b2i
            dr[ob + j] = x0r + a1r + a2r
            di[ob + j] = x0i + a1i + a2i
            # y1 = p1 - i q1, y4 = p1 + i q1, y2 = p2 - i q2, y3 = p2 + i q2
            dr[ob + lm + j] = p1r + q1i
            di[ob + lm + j] = p1i - q1r
            dr[ob + 4 * lm + j] = p1r - q1i
            di[ob + 4 * lm + j] = p1i + q1r
            dr[ob + 2 * lm + j] = p2r + q2i
            di[ob + 2 * lm + j] = p2i - q2r
            dr[ob + 3 * lm + j] = p2r - q2i
            di[ob + 3 * lm + j] = p2i + q2r


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _radix_any(sr, si, dr, di, l, m, p, tw_re, tw_im, to, dft_re, dft_im, do, ur, ui):
    """Radix-``p`` stage for any ``p``: twiddled inputs into ``ur, ui`` (length >= p*m*LANES),
    then the ``p``-point DFT as a dense sum with the plan's exact table."""
    ml = m * LANES
    for k in range(l):
        ib = k * p * ml
        for q in range(p):
            wr = tw_re[to + q * l + k]
            wi = tw_im[to + q * l + k]
            src = ib + q * ml
            dst = q * ml
            for j in range(ml):
                yr = sr[src + j]
                yi = si[src + j]
                ur[dst + j] = yr * wr - yi * wi
                ui[dst + j] = yr * wi + yi * wr
        for r in range(p):
            o = (k + l * r) * ml
            for j in range(ml):
                dr[o + j] = 0.0
                di[o + j] = 0.0
            for q in range(p):
                cr = dft_re[do + q * p + r]
                ci = dft_im[do + q * p + r]
                src = q * ml
                for j in range(ml):
                    dr[o + j] += ur[src + j] * cr - ui[src + j] * ci
                    di[o + j] += ur[src + j] * ci + ui[src + j] * cr


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _common_length_fft(blk, t0, win, half_lanes, ar, ai, br, bi, n, tw_re, tw_im, tw_off, pw, bin_scales):
    """The windowed transform for the common lengths (8 * 2^k up to 256, and 96, 160, 192,
    200) as a fixed sequence of stage calls with literal ``(l, m)`` (see module doc); the
    stages and twiddles are :func:`fft_plan`'s. Returns 0/1 as :func:`_run_stages` (where
    the result is), 2 when the last stage wrote the scaled powers into ``pw`` (L = 64), or
    -1 for any other length. Each branch spells out its constants on purpose: a table
    read at run time would leave LLVM the runtime strides."""
    if n == 64:
        _first8(blk, t0, win, half_lanes, ar, ai, 8)
        _radix8_power(ar, ai, pw, bin_scales, 8, 1, tw_re, tw_im, tw_off[1])
        return 2
    if n == 128:
        _first8(blk, t0, win, half_lanes, ar, ai, 16)
        _radix8(ar, ai, br, bi, 8, 2, tw_re, tw_im, tw_off[1])
        _radix2(br, bi, ar, ai, 64, 1, tw_re, tw_im, tw_off[2])
        return 0
    if n == 32:
        _first8(blk, t0, win, half_lanes, ar, ai, 4)
        _radix4(ar, ai, br, bi, 8, 1, tw_re, tw_im, tw_off[1])
        return 1
    if n == 256:
        _first8(blk, t0, win, half_lanes, ar, ai, 32)
        _radix8(ar, ai, br, bi, 8, 4, tw_re, tw_im, tw_off[1])
        _radix4(br, bi, ar, ai, 64, 1, tw_re, tw_im, tw_off[2])
        return 0
    if n == 16:
        _first8(blk, t0, win, half_lanes, ar, ai, 2)
        _radix2(ar, ai, br, bi, 8, 1, tw_re, tw_im, tw_off[1])
        return 1
    if n == 8:
        _first8(blk, t0, win, half_lanes, ar, ai, 1)
        return 0
    if n == 96:
        _first8(blk, t0, win, half_lanes, ar, ai, 12)
        _radix4(ar, ai, br, bi, 8, 3, tw_re, tw_im, tw_off[1])
        _radix3(br, bi, ar, ai, 32, 1, tw_re, tw_im, tw_off[2])
        return 0
    if n == 160:
        _first8(blk, t0, win, half_lanes, ar, ai, 20)
        _radix4(ar, ai, br, bi, 8, 5, tw_re, tw_im, tw_off[1])
        _radix5(br, bi, ar, ai, 32, 1, tw_re, tw_im, tw_off[2])
        return 0
    if n == 192:
        _first8(blk, t0, win, half_lanes, ar, ai, 24)
        _radix8(ar, ai, br, bi, 8, 3, tw_re, tw_im, tw_off[1])
        _radix3(br, bi, ar, ai, 64, 1, tw_re, tw_im, tw_off[2])
        return 0
    if n == 200:
        _first8(blk, t0, win, half_lanes, ar, ai, 25)
        _radix5(ar, ai, br, bi, 8, 5, tw_re, tw_im, tw_off[1])
        _radix5(br, bi, ar, ai, 40, 1, tw_re, tw_im, tw_off[2])
        return 0
    return -1


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _run_stages(ar, ai, br, bi, ur, ui, n, first, radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im):
    """Stages ``first..`` of the plan on the data in ``(ar, ai)``; returns 0 when the
    result ended in ``(ar, ai)`` and 1 when in ``(br, bi)``."""
    flip = 0
    for st in range(first, radix.shape[0]):
        p = radix[st]
        l = sub_len[st]
        m = n // (l * p)
        to = tw_off[st]
        if flip == 0:
            sr, si, dr, di = ar, ai, br, bi
        else:
            sr, si, dr, di = br, bi, ar, ai
        if p == 8:
            _radix8(sr, si, dr, di, l, m, tw_re, tw_im, to)
        elif p == 4:
            _radix4(sr, si, dr, di, l, m, tw_re, tw_im, to)
        elif p == 2:
            _radix2(sr, si, dr, di, l, m, tw_re, tw_im, to)
        elif p == 3:
            _radix3(sr, si, dr, di, l, m, tw_re, tw_im, to)
        elif p == 5:
            _radix5(sr, si, dr, di, l, m, tw_re, tw_im, to)
        else:
            _radix_any(sr, si, dr, di, l, m, p, tw_re, tw_im, to, dft_re, dft_im, dft_off[st], ur, ui)
        flip ^= 1
    return flip


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def windowed_fft_lanes(
    blk,
    t0,
    win,
    half_lanes,
    ar,
    ai,
    br,
    bi,
    ur,
    ui,
    n,
    radix,
    sub_len,
    tw_off,
    tw_re,
    tw_im,
    dft_off,
    dft_re,
    dft_im,
    pw,
    bin_scales,
):
    """Forward DFT of the windowed (``win``, (n,) float64) length-n segments starting at row
    ``t0`` of the transposed block ``blk`` (:func:`_transpose_block`), for the lanes
    ``half_lanes`` counts (:func:`_half_lanes`); ``ar ...
    ui`` scratch of length n*LANES. Returns 0 when the result is in ``(ar, ai)``, 1 when in
    ``(br, bi)``, 2 when its scaled powers are already in ``pw`` (n*LANES).
    A leading radix-8 stage takes the window as it loads (:func:`_first8`); otherwise the
    window pass runs first. The common lengths take :func:`_common_length_fft`."""
    done = _common_length_fft(blk, t0, win, half_lanes, ar, ai, br, bi, n, tw_re, tw_im, tw_off, pw, bin_scales)
    if done >= 0:
        return done
    if radix.shape[0] > 0 and radix[0] == 8:
        _first8(blk, t0, win, half_lanes, ar, ai, n // 8)
        return _run_stages(ar, ai, br, bi, ur, ui, n, 1, radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im)
    _window_segment(blk, t0, win, half_lanes, ar, ai)
    return _run_stages(ar, ai, br, bi, ur, ui, n, 0, radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im)


_CHUNK = 1024  # time samples of one channel block transposed at a time


_HALF = LANES // 2  # the fast transposes move 8 lanes at a time (LLVM's largest interleave group)


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _transpose8(x, c0, t_lo, t_len, hr, hi):
    """``hr[t * 8 + lane], hi[...] = x[c0 + lane, t_lo + t]`` for 8 lanes and t < t_len. With
    the literal lane count LLVM vectorises this as an interleaved store group (loads of 8
    samples per channel, an 8 x 8 shuffle transpose, vector stores): ~4x faster than a
    16-lane loop, which exceeds the largest group it forms. The sign guard lets LLVM drop
    numba's negative-index check on ``t_lo + t``, which otherwise blocks vectorisation."""
    if c0 < 0 or t_lo < 0:
        return
    for t in range(t_len):
        for ln in range(_HALF):
            v = x[c0 + ln, t_lo + t]
            hr[t * _HALF + ln] = v.real
            hi[t * _HALF + ln] = v.imag


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _transpose_block(x, c0, half_lanes, t_lo, t_len, blk):
    """The channel block ``x[c0 : c0 + nl, t_lo : t_lo + t_len]`` (``nl`` lanes, counted per
    8-lane half by ``half_lanes``, :func:`_half_lanes`) transposed into
    ``blk = (lr, li, hr, hi)`` (:func:`_transpose_halves`): two 8-lane halves, ``lr[t * 8 +
    lane] = x[c0 + lane, t_lo + t].real`` for lanes 0-7, ``hr`` likewise for lanes 8-15, in
    their own dtype. Lanes >= nl keep their (finite) old contents, whose results are
    discarded. A full block takes :func:`_transpose8` per half; the first stage reads the
    halves directly, so the 16-lane interleave (LLVM forms no 16-member group) never runs."""
    if half_lanes[1] == _HALF:
        _transpose8(x, c0, t_lo, t_len, blk[0], blk[1])
        _transpose8(x, c0 + _HALF, t_lo, t_len, blk[2], blk[3])
        return
    for h in range(2):
        hl = min(_HALF, half_lanes[h])  # bounded on purpose: this short loop stays scalar, ~5 % faster
        if hl <= 0:
            break
        dr = blk[2 * h]
        di = blk[2 * h + 1]
        for t in range(t_len):
            for ln in range(hl):
                v = x[c0 + h * _HALF + ln, t_lo + t]
                dr[t * _HALF + ln] = v.real
                di[t * _HALF + ln] = v.imag


@njit(cache=True, nogil=True, _nrt=False)
def _half_lanes(nl, out):
    """``out[h]`` = the lanes of an ``nl``-lane block in 8-lane half h. The first stage's
    lane loops read their counts from this array on purpose (:func:`_first8`)."""
    out[0] = min(_HALF, nl)
    out[1] = nl - out[0]


@njit(cache=True, nogil=True)
def _lane_major(v):
    """``out[i * LANES + lane] = v[i]``: a per-row factor repeated across the lanes."""
    out = np.empty(v.shape[0] * LANES)
    for i in range(v.shape[0]):
        for ln in range(LANES):
            out[i * LANES + ln] = v[i]
    return out


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _window_segment(blk, t0, win, half_lanes, ar, ai):
    """``(ar, ai)[t * LANES + lane] = win[t] * sample t0 + t of the lane`` from the transposed
    block ``blk``, for the lanes ``half_lanes`` counts (a lane loop with a count read from
    memory, as in :func:`_first8`)."""
    n = win.shape[0]
    for h in range(2):
        hl = half_lanes[h]
        if hl <= 0:
            break
        sr = blk[2 * h][t0 * _HALF :]
        si = blk[2 * h + 1][t0 * _HALF :]
        for t in range(n):
            wt = win[t]
            o = t * LANES + h * _HALF
            for ln in range(hl):
                ar[o + ln] = sr[t * _HALF + ln] * wt
                ai[o + ln] = si[t * _HALF + ln] * wt


@njit(cache=True, nogil=True)
def _bin_scales(n, n_freq, onesided, scale):
    """Per-bin PSD scale in lane-major order for all n bins: ``scale``, doubled for the
    inner one-sided bins (as scipy; ``x * (2 * scale) == 2 * (x * scale)`` exactly). A fused
    last stage (:func:`_radix8_power`) scales every bin, so bins past ``n_freq`` (the
    one-sided spectrum drops them) are covered too."""
    bs = np.full(n, scale)
    if onesided:
        last = n_freq - 1 if n % 2 == 0 else n_freq
        for k in range(1, last):
            bs[k] = 2.0 * scale
    return _lane_major(bs)


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _scatter_power(pw, out, c0, nl, n_freq, stride_k, base):
    """``out[(c0 + lane) * n_freq * stride_k + k * stride_k + base] = pw[k * LANES + lane]``
    for lanes < nl: ``out`` is the flat (C, n_freq, stride_k) output, ``base`` the segment.
    The sign guard and the per-lane view let LLVM drop numba's negative-index checks
    (1.6x)."""
    if c0 < 0 or stride_k < 1 or base < 0:
        return
    per_ch = n_freq * stride_k
    for ln in range(nl):
        row = out[(c0 + ln) * per_ch + base :]
        for k in range(n_freq):
            row[k * stride_k] = pw[k * LANES + ln]


@njit(cache=True, nogil=True, _nrt=False, fastmath=_CONTRACT)
def _store_power(done, ar, ai, br, bi, bin_scales, out, c0, nl, n_freq, stride_k, base, pw):
    """Scatter the powers of the transform :func:`windowed_fft_lanes` left where ``done``
    says: 0/1 in ``(ar, ai)``/``(br, bi)``, computed here lane-major into ``pw`` (n *
    LANES, out's dtype: the same single rounding as storing them directly) in one
    unit-stride loop that vectorises; 2 already in ``pw`` (n * LANES: all n bins)."""
    if done != 2:
        rr = ar if done == 0 else br
        ri = ai if done == 0 else bi
        for i in range(n_freq * LANES):
            pw[i] = (rr[i] * rr[i] + ri[i] * ri[i]) * bin_scales[i]
    _scatter_power(pw, out, c0, nl, n_freq, stride_k, base)


@njit(cache=True, nogil=True)
def _transpose_halves(t_len, dtype):
    """A transposed block for :func:`_transpose_block`: four separate zeroed arrays of
    t_len * 8 (rows of one 2-D array defeat the vectoriser's alias checks: 5x slower)."""
    return (
        np.zeros(t_len * _HALF, dtype=dtype),
        np.zeros(t_len * _HALF, dtype=dtype),
        np.zeros(t_len * _HALF, dtype=dtype),
        np.zeros(t_len * _HALF, dtype=dtype),
    )


@njit(cache=True, nogil=True)
def _scratch(n):
    """The transform buffers (ar, ai, br, bi, ur, ui), zeroed: the first stage skips lanes
    past a partial block's channels, and later stages must find finite values there."""
    return (
        np.zeros(n * LANES),
        np.zeros(n * LANES),
        np.zeros(n * LANES),
        np.zeros(n * LANES),
        np.zeros(n * LANES),
        np.zeros(n * LANES),
    )


@njit(cache=True, nogil=True)
def spectrogram_kernel(
    x, win, hop, n_freq, onesided, scale, out, radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im
):
    """PSD spectrogram of every row of ``x``.

    x : (C, T) real or complex; win : (L,) float64; out : (C, n_freq, n_seg) float32/64,
    filled with ``|FFT(win * segment)|^2 * scale`` (one-sided bins doubled as in scipy).
    Lanes run over ``LANES`` channels; each channel block is transposed (two 8-lane
    halves, the input's precision) once per chunk of segments, so overlapping segments are
    not re-gathered.
    """
    n_ch = x.shape[0]
    n = win.shape[0]
    n_seg = out.shape[2]
    bin_scales = _bin_scales(n, n_freq, onesided, scale)
    group = max(1, (max(_CHUNK, n) - n) // hop + 1)
    group = min(group, n_seg)
    span = (group - 1) * hop + n
    blk = _transpose_halves(span, x.real.dtype)
    flat = out.reshape(-1)
    ar, ai, br, bi, ur, ui = _scratch(n)
    pw = np.empty(n * LANES, dtype=out.dtype)  # n bins: a fused last stage writes them all
    half_lanes = np.empty(2, dtype=np.int64)
    for c0 in range(0, n_ch, LANES):
        nl = min(LANES, n_ch - c0)
        _half_lanes(nl, half_lanes)
        for s0 in range(0, n_seg, group):
            ns = min(group, n_seg - s0)
            _transpose_block(x, c0, half_lanes, s0 * hop, (ns - 1) * hop + n, blk)
            for j in range(ns):
                done = windowed_fft_lanes(
                    blk,
                    j * hop,
                    win,
                    half_lanes,
                    ar,
                    ai,
                    br,
                    bi,
                    ur,
                    ui,
                    n,
                    radix,
                    sub_len,
                    tw_off,
                    tw_re,
                    tw_im,
                    dft_off,
                    dft_re,
                    dft_im,
                    pw,
                    bin_scales,
                )
                _store_power(done, ar, ai, br, bi, bin_scales, flat, c0, nl, n_freq, n_seg, s0 + j, pw)


@njit(cache=True, nogil=True)
def streaming_buffers(n, n_freq, onesided, scale, win, seg_ring):
    """The tables and scratch :func:`streaming_push_kernel` reuses on every push: (bin
    scales, window, transposed block, ar, ai, br, bi, ur, ui, powers in ``seg_ring``'s
    dtype, lanes per half)."""
    ar, ai, br, bi, ur, ui = _scratch(n)
    return (
        _bin_scales(n, n_freq, onesided, scale),
        win,
        _transpose_halves(n, np.float64),
        ar,
        ai,
        br,
        bi,
        ur,
        ui,
        np.empty(n * LANES, dtype=seg_ring.dtype),
        np.empty(2, dtype=np.int64),
    )


@njit(cache=True, nogil=True)
def streaming_push_kernel(
    sample, raw, pos, n_freq, seg_ring, seg_slot, bufs, radix, sub_len, tw_off, tw_re, tw_im, dft_off, dft_re, dft_im
):
    """Append ``sample`` (C,) to the doubled raw ring ``raw`` (C, 2L) at ``pos`` and, when a
    full segment is available (``seg_slot >= 0``), write the PSD of the newest segment into
    ``seg_ring[seg_slot]`` (C, n_freq), with the batch kernel's arithmetic (bit-equal).
    ``bufs`` from :func:`streaming_buffers` (prepared once per stream). Returns nothing;
    the caller tracks positions."""
    n_ch = raw.shape[0]
    n = raw.shape[1] // 2
    for c in range(n_ch):
        raw[c, pos] = sample[c]
        raw[c, pos + n] = sample[c]
    if seg_slot < 0:
        return
    bin_scales, win, blk, ar, ai, br, bi, ur, ui, pw, half_lanes = bufs
    ring = seg_ring.reshape(-1)
    base = seg_slot * n_ch * n_freq
    for c0 in range(0, n_ch, LANES):
        nl = min(LANES, n_ch - c0)
        _half_lanes(nl, half_lanes)
        # the L samples ending at pos are raw[c, pos+1 : pos+1+L]
        _transpose_block(raw, c0, half_lanes, pos + 1, n, blk)
        done = windowed_fft_lanes(
            blk,
            0,
            win,
            half_lanes,
            ar,
            ai,
            br,
            bi,
            ur,
            ui,
            n,
            radix,
            sub_len,
            tw_off,
            tw_re,
            tw_im,
            dft_off,
            dft_re,
            dft_im,
            pw,
            bin_scales,
        )
        _store_power(done, ar, ai, br, bi, bin_scales, ring, c0, nl, n_freq, 1, base, pw)


@njit(cache=True, nogil=True, inline="always")
def _interleave(slots, flat, n, n_seg):
    """flat[n_seg*i + j] = slots[j][i] for the n_seg flat slots (a tuple). Called with a
    literal ``n_seg`` and inlined, so LLVM unrolls ``j`` and vectorises ``i`` as one
    interleaved store group."""
    for i in range(n):
        for j in range(n_seg):
            flat[n_seg * i + j] = slots[j][i]


@njit(cache=True, nogil=True)
def gather_window_kernel(seg_ring, first_start, hop, out):
    """out[c, k, j] = seg_ring[(first_start + j*hop) % R, c, k] for the window's segments
    (both streaming methods keep their segment powers as ``seg_ring`` (R, C, n_freq)).

    Up to 5 segments the output is written in one interleaved pass over the flat slots
    (:func:`_interleave`, literal ``n_seg``): 2.5-2.7x faster than a strided pass per
    segment (3 segments, 384 x 64 float32: 12.5 vs 33 us). More segments take
    the strided passes."""
    n_ring = seg_ring.shape[0]
    n_seg = out.shape[2]
    n = out.shape[0] * out.shape[1]
    flat = out.reshape(-1)
    a = seg_ring[first_start % n_ring].reshape(-1)
    if n_seg == 1:
        _interleave((a,), flat, n, 1)
        return
    b = seg_ring[(first_start + hop) % n_ring].reshape(-1)
    if n_seg == 2:
        _interleave((a, b), flat, n, 2)
        return
    c = seg_ring[(first_start + 2 * hop) % n_ring].reshape(-1)
    if n_seg == 3:
        _interleave((a, b, c), flat, n, 3)
        return
    d = seg_ring[(first_start + 3 * hop) % n_ring].reshape(-1)
    if n_seg == 4:
        _interleave((a, b, c, d), flat, n, 4)
        return
    e = seg_ring[(first_start + 4 * hop) % n_ring].reshape(-1)
    if n_seg == 5:
        _interleave((a, b, c, d, e), flat, n, 5)
        return
    for j in range(n_seg):
        src = seg_ring[(first_start + j * hop) % n_ring].reshape(-1)
        dst = flat[j:]
        for i in range(n):
            dst[i * n_seg] = src[i]
