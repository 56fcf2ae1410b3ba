"""One W-JEPA control step as a single numba call: encode q_t, roll the predictor out over
the imagined C-JEPA latents, decode the powers.

The arithmetic is :meth:`rfwm.wjepa.networks.WJEPA.predict_power` for a batch of one, in
float32 like PyTorch, with the weights copied out of the model once:

* convolutions (3x3, padding 1) through :func:`rfwm.infra.fastnn.conv2d_elu` (im2col times the
  weights, BLAS sgemm, which numba calls directly: pin OPENBLAS_NUM_THREADS=1 as the CLI does);
* linear layers as sums of weight rows scaled by the inputs (transposed weights, inner
  loops over the outputs), so LLVM vectorises them without reordering any sum;
* the predictor's conditioning ``Linear([h, onehot(z)])`` adds the 32 weight rows that
  the one-hot z selects instead of multiplying by 1024 mostly-zero inputs.

Only the summation order differs from PyTorch (rounding ~1e-6 relative, tested against
the model). The eager PyTorch forward at batch 1 is tens of operator dispatches
(0.8–1.4 ms here); this is one call, 4–4.5x faster (``benchmarks/bench_wjepa.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rfwm.infra.errors import InputError
from rfwm.infra.fastnn import add_onehot_rows, conv2d_elu, sigmoid, transposed
from rfwm.infra.fastnn import elu as _elu
from rfwm.infra.fastnn import f32 as _f32
from rfwm.infra.fastnn import layer_norm as _layer_norm
from rfwm.infra.fastnn import linear as _linear
from rfwm.wjepa.networks import WJEPA


@njit(cache=True, nogil=True)
def _predict(
    x,
    side,
    h,
    z,
    image,
    norm_mean,
    norm_std,
    side_mean,
    side_std,
    c1w,
    c1b,
    c2w,
    c2b,
    xs,
    a1,
    a2,
    mlp_wt,
    mlp_b,
    head1_wt,
    head1_b,
    head2_wt,
    head2_b,
    cond_h_wt,
    cond_z_rows,
    cond_b,
    conditioned,
    p1_wt,
    p1_b,
    p2_wt,
    p2_b,
    p3_wt,
    p3_b,
    pw1_wt,
    pw1_b,
    pw2_w,
    pw2_b,
    p_lo,
    p_hi,
    out,
):
    """x: the image (C, H, W), or for the MLP encoder the vector as (1, 1, F); side (S,);
    h (K, D); z (K, G) class indices (any integer dtype) -> out (K,) W: p_hat_{t+k|t},
    k = 1..K. The image buffers (xs, a1, a2) are reused across calls. Returns False (out
    untouched) when a class index is outside 0..classes-1, else True."""
    n_classes = cond_z_rows.shape[0] // z.shape[1] if z.shape[1] > 0 else 1
    for k in range(z.shape[0]):
        for g in range(z.shape[1]):
            if z[k, g] < 0 or z[k, g] >= n_classes:
                return False
    latent = head2_wt.shape[1]
    # --- encoder
    if image:
        c_in, hgt, wid = x.shape
        for c in range(c_in):
            for i in range(hgt):
                for j in range(wid):
                    xs[c, i, j] = (x[c, i, j] - norm_mean[c]) / norm_std[c]
        conv2d_elu(xs, c1w, c1b, 3, 1, 1, a1)
        conv2d_elu(a1, c2w, c2b, 3, 2, 1, a2)
        feat = a2.ravel()  # (channel, y, x), as torch flattens it
    else:
        xv = x.ravel()
        xn = np.empty(xv.shape[0], dtype=np.float32)
        for i in range(xv.shape[0]):
            xn[i] = (xv[i] - norm_mean[i]) / norm_std[i]
        feat = np.empty(mlp_b.shape[0], dtype=np.float32)
        _linear(xn, mlp_wt, mlp_b, feat, True)
    n_feat = feat.shape[0]
    f = np.empty(n_feat + side.shape[0], dtype=np.float32)
    f[:n_feat] = feat
    for i in range(side.shape[0]):
        f[n_feat + i] = (side[i] - side_mean[i]) / side_std[i]
    hid = np.empty(head1_b.shape[0], dtype=np.float32)
    _linear(f, head1_wt, head1_b, hid, True)
    c = np.empty(latent, dtype=np.float32)
    _linear(hid, head2_wt, head2_b, c, False)
    _layer_norm(c)
    # --- predictor rollout and power head
    n_cond = cond_b.shape[0]
    inp = np.empty(latent + (n_cond if conditioned else 0), dtype=np.float32)
    cond = np.empty(n_cond, dtype=np.float32)
    u1 = np.empty(p1_b.shape[0], dtype=np.float32)
    u2 = np.empty(p2_b.shape[0], dtype=np.float32)
    dc = np.empty(latent, dtype=np.float32)
    ph = np.empty(pw1_b.shape[0], dtype=np.float32)
    for k in range(h.shape[0]):
        inp[:latent] = c
        if conditioned:
            _linear(h[k], cond_h_wt, cond_b, cond, False)
            add_onehot_rows(cond, cond_z_rows, z[k], n_classes, 0)
            for o in range(n_cond):
                inp[latent + o] = _elu(cond[o])
        _linear(inp, p1_wt, p1_b, u1, True)
        _linear(u1, p2_wt, p2_b, u2, True)
        _linear(u2, p3_wt, p3_b, dc, False)
        for i in range(latent):
            c[i] = c[i] + dc[i]
        _layer_norm(c)
        _linear(c, pw1_wt, pw1_b, ph, True)
        s = pw2_b[0]
        for i in range(ph.shape[0]):
            s += ph[i] * pw2_w[i]
        out[k] = p_lo + (p_hi - p_lo) * sigmoid(s)  # float32 arithmetic, stored exactly in float64
    return True


class FastPredictor:
    """``model.predict_power`` for one step (batch 1) through :func:`_predict`.

    Built from a trained :class:`WJEPA` (its weights are copied: rebuild after changing
    them). ``__call__(x, side, h, z)`` takes one q_t (``x`` of ``cfg.input_shape`` or
    flattened, ``side`` (side_dim,) or None), the imagined latents h (K, deter) and z
    class indices (K, groups), and returns p_hat_{t+k|t} (K,) float64 W, k = 1..K.
    """

    def __init__(self, model: WJEPA):
        cfg = model.cfg
        enc, pred, head = model.encoder, model.predictor, model.power_head
        self.cfg = cfg
        self.image = enc.image
        self.input_shape = tuple(cfg.input_shape)
        empty2 = np.zeros((1, 1), np.float32)
        empty1 = np.zeros(1, np.float32)
        if self.image:
            conv1, conv2 = enc.body[0], enc.body[2]
            c, hgt, wid = self.input_shape
            o1, o2 = conv1.out_channels, conv2.out_channels
            self._conv = (
                _f32(conv1.weight).reshape(o1, -1),
                _f32(conv1.bias),
                _f32(conv2.weight).reshape(o2, -1),
                _f32(conv2.bias),
                np.zeros((c, hgt, wid), np.float32),
                np.zeros((o1, hgt, wid), np.float32),
                np.zeros((o2, (hgt + 1) // 2, (wid + 1) // 2), np.float32),
            )
            self._mlp = (empty2, empty1)
        else:
            e3 = np.zeros((1, 1, 1), np.float32)
            self._conv = (empty2, empty1, empty2, empty1, e3, e3, e3)
            self._mlp = (_f32(enc.body[0].weight).T.copy(), _f32(enc.body[0].bias))
        self._norm = (
            _f32(enc.norm.mean).ravel(),
            _f32(enc.norm.std).ravel(),
            _f32(enc.side_norm.mean).ravel()[: cfg.side_dim],
            _f32(enc.side_norm.std).ravel()[: cfg.side_dim],
        )
        self._head = (
            transposed(enc.head[0]),
            _f32(enc.head[0].bias),
            _f32(enc.head[2].weight).T.copy(),
            _f32(enc.head[2].bias),
        )
        wc = _f32(pred.cond[0].weight)
        self._cond = (
            wc[:, : cfg.deter].T.copy(),
            wc[:, cfg.deter :].T.copy(),
            _f32(pred.cond[0].bias),
            bool(cfg.conditioned),
        )
        net = pred.net
        self._pred = (
            _f32(net[0].weight).T.copy(),
            _f32(net[0].bias),
            _f32(net[2].weight).T.copy(),
            _f32(net[2].bias),
            _f32(net[4].weight).T.copy(),
            _f32(net[4].bias),
        )
        self._power = (
            _f32(head.net[0].weight).T.copy(),
            _f32(head.net[0].bias),
            _f32(head.net[2].weight).ravel(),
            _f32(head.net[2].bias),
            np.float32(cfg.p_min_w),
            np.float32(cfg.p_max_w),
        )
        self._no_side = np.zeros(0, np.float32)
        self._n_in = int(np.prod(self.input_shape))
        self._x_shape = self.input_shape if self.image else (1, 1, self._n_in)

    def __call__(self, x, side, h, z) -> np.ndarray:
        cfg = self.cfg
        x = np.ascontiguousarray(x, dtype=np.float32)  # no copy when it already is
        if x.size != self._n_in:
            raise InputError(f"q_t must have {self._n_in} values {self.input_shape}, got shape {x.shape}")
        x = x.reshape(self._x_shape)
        if cfg.side_dim:
            if side is None or np.size(side) != cfg.side_dim:
                raise InputError(
                    f"side vector must have {cfg.side_dim} values, got {None if side is None else np.shape(side)}"
                )
            side = np.ascontiguousarray(side, dtype=np.float32).reshape(-1)
        else:
            side = self._no_side
        h = np.ascontiguousarray(h, dtype=np.float32)
        z = np.asarray(z)
        if z.dtype.kind not in "iu":
            z = z.astype(np.int64)
        if h.ndim != 2 or h.shape[1] != cfg.deter or z.shape != (h.shape[0], cfg.groups):
            raise InputError(
                f"imagined latents must be h (K, {cfg.deter}) and z (K, {cfg.groups}), got {h.shape} and {z.shape}"
            )
        out = np.empty(h.shape[0])
        if not _predict(
            x,
            side,
            h,
            np.ascontiguousarray(z),
            self.image,
            *self._norm,
            *self._conv,
            *self._mlp,
            *self._head,
            *self._cond,
            *self._pred,
            *self._power,
            out,
        ):
            raise InputError(f"z class indices must be in 0..{cfg.classes - 1}")
        return out
