"""Mixed-radix FFT plans for the numba spectrogram kernels.

A plan for length ``n`` factors it as radix-8 stages first, then one 4 or 2 for the rest of
the power of two, then 3, 5 and any other primes, and holds the twiddle tables of a self-sorting (Stockham) decimation-in-time
FFT. Stage ``st`` with radix ``p`` combines length-``l`` sub-transforms into length
``l*p`` ones; with ``m = n / (l*p)``::

    X_{lp}[k + l*r, s] = sum_q  w_p^{q r} * (w_{lp}^{q k} * X_l[k, q*m + s])

where ``X_l[k, s]`` is stored at flat index ``k*(n/l) + s`` and ``w_N = exp(-2j*pi/N)``.
After the last stage the buffer holds the DFT in natural order.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


def factorize(n: int) -> list[int]:
    """Radices for an ``n``-point FFT: 8s, then a 4 or a 2, then odd primes ascending."""
    if n < 1:
        raise ValueError(f"FFT length must be >= 1, got {n}")
    factors: list[int] = []
    while n % 8 == 0:
        factors.append(8)
        n //= 8
    if n % 4 == 0:
        factors.append(4)
        n //= 4
    if n % 2 == 0:
        factors.append(2)
        n //= 2
    p = 3
    while n > 1:
        while n % p == 0:
            factors.append(p)
            n //= p
        p += 2
        if p * p > n and n > 1:
            factors.append(n)
            break
    return factors


@dataclass(frozen=True)
class FFTPlan:
    """Twiddle tables for :func:`rfwm.representations.spectrogram` kernels (all 1-D arrays)."""

    n: int
    radix: np.ndarray  # (n_stages,) int64
    sub_len: np.ndarray  # (n_stages,) int64: l, the sub-transform length before the stage
    tw_off: np.ndarray  # (n_stages,) int64 offsets into tw_re / tw_im (index q*l + k)
    tw_re: np.ndarray
    tw_im: np.ndarray
    dft_off: np.ndarray  # (n_stages,) int64 offsets into dft_re / dft_im (index q*p + r)
    dft_re: np.ndarray
    dft_im: np.ndarray


@lru_cache(maxsize=256)
def fft_plan(n: int) -> FFTPlan:
    factors = factorize(n)
    radix, sub_len, tw_off, dft_off = [], [], [], []
    tw_re, tw_im, dft_re, dft_im = [], [], [], []
    l = 1
    t_off = d_off = 0
    for p in factors:
        radix.append(p)
        sub_len.append(l)
        tw_off.append(t_off)
        dft_off.append(d_off)
        q, k = np.meshgrid(np.arange(p), np.arange(l), indexing="ij")
        ang = -2.0 * np.pi * (q * k).ravel() / (l * p)
        tw_re.append(np.cos(ang))
        tw_im.append(np.sin(ang))
        qq, rr = np.meshgrid(np.arange(p), np.arange(p), indexing="ij")
        # reduce q*r mod p before the angle so that the table is exact at symmetric points
        dang = -2.0 * np.pi * ((qq * rr) % p).ravel() / p
        dft_re.append(np.cos(dang))
        dft_im.append(np.sin(dang))
        t_off += p * l
        d_off += p * p
        l *= p
    cat = lambda xs: np.ascontiguousarray(np.concatenate(xs) if xs else np.zeros(0), dtype=np.float64)  # noqa: E731
    as_i = lambda xs: np.asarray(xs, dtype=np.int64)  # noqa: E731
    return FFTPlan(
        n, as_i(radix), as_i(sub_len), as_i(tw_off), cat(tw_re), cat(tw_im), as_i(dft_off), cat(dft_re), cat(dft_im)
    )
