"""Numba building blocks for running small trained torch models one step at a time.

Batch-1 inference in PyTorch is dominated by operator dispatch (~10 us per op); these
kernels let a whole control step run as one numba call. Conventions: float32 like
PyTorch; linear layers take the *transposed* weight (in, out), so the inner loops run
over the outputs and vectorise without reordering any sum; only the summation order
differs from PyTorch (rounding ~1e-6 relative, tested against the models).
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit

LN_EPS = 1e-5  # torch.nn.functional.layer_norm's default


@njit(cache=True, nogil=True, inline="always")
def elu(v):
    """ELU (alpha 1) of a float32 value, branch-free arithmetic so loops over it vectorise.

    For v < 0, expm1(v) in float64: expm1(w) of w = v/16 by its Taylor series (degree 14,
    |w| <= 1.25 after clamping v at -20, where expm1 is -1 in float32), then four
    doublings expm1(2w) = expm1(w) * (expm1(w) + 2), which never subtract nearly equal
    numbers. Relative error ~1e-12, far below float32 rounding."""
    w = max(np.float64(v), -20.0) * 0.0625
    q = 1.1470745597729725e-11
    q = q * w + 1.6059043836821613e-10
    q = q * w + 2.08767569878681e-09
    q = q * w + 2.505210838544172e-08
    q = q * w + 2.755731922398589e-07
    q = q * w + 2.7557319223985893e-06
    q = q * w + 2.48015873015873e-05
    q = q * w + 0.0001984126984126984
    q = q * w + 0.001388888888888889
    q = q * w + 0.008333333333333333
    q = q * w + 0.041666666666666664
    q = q * w + 0.16666666666666666
    q = q * w + 0.5
    q = q * w + 1.0
    q = q * w
    for _ in range(4):
        q = q * (q + 2.0)
    return v if v > 0 else np.float32(q)


@njit(cache=True, nogil=True)
def linear(x, wt, b, out, apply_elu):
    """out = x @ wt + b (wt is the transposed (in, out) weight), optionally ELU. Four input
    rows per pass over ``out`` (one load and store of ``out`` per four multiply-adds)."""
    n_in, n_out = wt.shape
    for o in range(n_out):
        out[o] = b[o]
    i = 0
    while i + 4 <= n_in:
        x0, x1, x2, x3 = x[i], x[i + 1], x[i + 2], x[i + 3]
        for o in range(n_out):
            out[o] += x0 * wt[i, o] + x1 * wt[i + 1, o] + x2 * wt[i + 2, o] + x3 * wt[i + 3, o]
        i += 4
    while i < n_in:
        xi = x[i]
        for o in range(n_out):
            out[o] += xi * wt[i, o]
        i += 1
    if apply_elu:
        for o in range(n_out):
            out[o] = elu(out[o])


@njit(cache=True, nogil=True)
def layer_norm(x):
    n = x.shape[0]
    mean = np.float32(0.0)
    for i in range(n):
        mean += x[i]
    mean /= n
    var = np.float32(0.0)
    for i in range(n):
        d = x[i] - mean
        var += d * d
    inv = np.float32(1.0) / np.sqrt(var / n + np.float32(LN_EPS))
    for i in range(n):
        x[i] = (x[i] - mean) * inv


@njit(cache=True, nogil=True)
def layer_norm_affine(x, gamma, beta):
    """In place: LayerNorm over the whole vector, then ``* gamma + beta``."""
    layer_norm(x)
    for i in range(x.shape[0]):
        x[i] = x[i] * gamma[i] + beta[i]


@njit(cache=True, nogil=True, inline="always")
def sigmoid(v):
    return np.float32(1.0) / (np.float32(1.0) + np.exp(-v))


@njit(cache=True, nogil=True)
def conv2d_elu(x, w, b, k, stride, pad, out):
    """Convolution (k x k kernel, ``stride``, zero padding ``pad``) then ELU, channel-major:
    x (C, H, W) -> out (O, Ho, Wo); ``w`` is torch's weight reshaped to (O, C*k*k).
    An im2col matrix (C*k*k, Ho*Wo) from a zero-bordered copy of x times the weights
    (BLAS sgemm, which numba calls directly: pin OPENBLAS_NUM_THREADS=1 as the CLI does)."""
    c_in, hgt, wid = x.shape
    n_out, ho, wo = out.shape
    xp = np.zeros((c_in, hgt + 2 * pad, wid + 2 * pad), dtype=np.float32)
    xp[:, pad : pad + hgt, pad : pad + wid] = x
    col = np.empty((c_in * k * k, ho * wo), dtype=np.float32)
    for c in range(c_in):
        for ky in range(k):
            for kx in range(k):
                row = col[(c * k + ky) * k + kx]
                for y in range(ho):
                    # views indexed by the loop counter: no negative-index checks in the copy
                    src = xp[c, y * stride + ky, kx::stride]
                    dst = row[y * wo : (y + 1) * wo]
                    for xo in range(wo):
                        dst[xo] = src[xo]
    acc = np.dot(w, col)
    flat = out.reshape(n_out, ho * wo)
    for o in range(n_out):
        bo = b[o]
        for p in range(ho * wo):
            flat[o, p] = elu(acc[o, p] + bo)


@njit(cache=True, nogil=True)
def add_onehot_rows(out, rows, index, stride, first):
    """out += sum_g rows[first + g * stride + index[g]] over the groups g with index[g] >= 0:
    a linear layer (transposed weight ``rows``) applied to concatenated one-hot vectors
    (an all-zero group has index -1), without the multiplications by 0."""
    for g in range(index.shape[0]):
        if index[g] >= 0:
            r = first + g * stride + index[g]
            for o in range(out.shape[0]):
                out[o] += rows[r, o]


def f32(t: torch.Tensor) -> np.ndarray:
    """A tensor as a C-contiguous float32 array (a copy, detached)."""
    return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)


def transposed(layer: torch.nn.Linear) -> np.ndarray:
    """The (in, out) float32 weight of ``layer``, as :func:`linear` takes it."""
    return np.ascontiguousarray(f32(layer.weight).T)
