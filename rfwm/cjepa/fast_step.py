"""C-JEPA's per-step latent dynamics as numba calls (batch 1, deterministic latents).

What :class:`rfwm.cjepa.agent.CJEPAAgent` runs every control step besides the image
encoder: the RSSM's deterministic step, its prior and posterior, the actor, and the
controller's H-step imagination, with the arithmetic of :mod:`rfwm.cjepa.networks` in
float32 and the weights copied out of the model once (see :mod:`rfwm.infra.fastnn`).

Latents are one-hot categoricals, so every linear layer that reads z (or the action)
adds the selected weight rows instead of multiplying by mostly-zero inputs; ``z`` is
passed as class indices (G,), -1 for a group that is all zero (the initial state), and
an action index of -1 means no previous action. Argmax ties go to the first index, as in
torch, and the imagination takes the prior's mode from the raw logits (the log-probability
transform is increasing); only the summation order differs from PyTorch (states agree to
~1e-6, modes and actions exactly on the tested states).
"""

from __future__ import annotations

import numpy as np
import torch
from numba import njit

from rfwm.cjepa.networks import CJEPA
from rfwm.infra.fastnn import add_onehot_rows, conv2d_elu, elu, f32, layer_norm_affine, linear, sigmoid, transposed
from rfwm.observation import normalize


@njit(cache=True, nogil=True)
def _add_onehots(out, rows, z_idx, classes, action, stoch):
    """out += the rows of the transposed weight ``rows`` that z (G indices) and the action
    select (z occupies the first G*classes inputs, the action the next ones)."""
    add_onehot_rows(out, rows, z_idx, classes, 0)
    if action >= 0:
        for o in range(out.shape[0]):
            out[o] += rows[stoch + action, o]


@njit(cache=True, nogil=True)
def _step_deter(h, z_idx, action, classes, inp_wt, inp_b, inp_g, inp_be, cell_wt, cell_g, cell_be, out):
    """h_t = GRU(ELU(LN(W [z, a] + b)), h_{t-1}) with the LayerNorm-ed gates -> out (D,)."""
    hidden = inp_b.shape[0]
    deter = h.shape[0]
    xh = np.empty(hidden + deter, dtype=np.float32)
    x = xh[:hidden]
    x[:] = inp_b
    _add_onehots(x, inp_wt, z_idx, classes, action, z_idx.shape[0] * classes)
    layer_norm_affine(x, inp_g, inp_be)
    for i in range(hidden):
        x[i] = elu(x[i])
    xh[hidden:] = h
    parts = np.empty(3 * deter, dtype=np.float32)
    linear(xh, cell_wt, np.zeros(3 * deter, dtype=np.float32), parts, False)
    layer_norm_affine(parts, cell_g, cell_be)
    one = np.float32(1.0)
    for i in range(deter):
        reset = sigmoid(parts[i])
        cand = np.tanh(reset * parts[deter + i])
        update = sigmoid(parts[2 * deter + i] - one)
        out[i] = update * cand + (one - update) * h[i]


@njit(cache=True, nogil=True)
def _mlp1(x, w1t, b1, g1, be1, w2t, b2, out):
    """Linear -> LN -> ELU -> Linear (``mlp(..., layers=1)``)."""
    u = np.empty(b1.shape[0], dtype=np.float32)
    linear(x, w1t, b1, u, False)
    layer_norm_affine(u, g1, be1)
    for i in range(u.shape[0]):
        u[i] = elu(u[i])
    linear(u, w2t, b2, out, False)


@njit(cache=True, nogil=True)
def _log_probs(raw, groups, classes, unimix, out):
    """(G*C,) raw logits -> out (G, C): log((1 - unimix) softmax + unimix / C) per group."""
    for g in range(groups):
        m = raw[g * classes]
        for c in range(1, classes):
            m = max(m, raw[g * classes + c])
        s = np.float32(0.0)
        for c in range(classes):
            e = np.exp(raw[g * classes + c] - m)
            out[g, c] = e
            s += e
        for c in range(classes):
            out[g, c] = np.log((np.float32(1.0) - unimix) * (out[g, c] / s) + unimix / classes)


@njit(cache=True, nogil=True)
def _argmax_rows(logp, out):
    for g in range(logp.shape[0]):
        best = 0
        for c in range(1, logp.shape[1]):
            if logp[g, c] > logp[g, best]:
                best = c
        out[g] = best


@njit(cache=True, nogil=True)
def _prior(h, groups, classes, unimix, w1t, b1, g1, be1, w2t, b2, logp):
    raw = np.empty(b2.shape[0], dtype=np.float32)
    _mlp1(h, w1t, b1, g1, be1, w2t, b2, raw)
    _log_probs(raw, groups, classes, unimix, logp)


@njit(cache=True, nogil=True)
def _actor(h, z_idx, classes, w1t, b1, g1, be1, w2t, b2, g2, be2, w3t, b3):
    """argmax of the actor's logits for the features [h, onehot(z)]."""
    deter = h.shape[0]
    u = np.empty(b1.shape[0], dtype=np.float32)
    linear(h, w1t[:deter], b1, u, False)
    _add_onehots(u, w1t[deter:], z_idx, classes, -1, 0)
    layer_norm_affine(u, g1, be1)
    for i in range(u.shape[0]):
        u[i] = elu(u[i])
    v = np.empty(b2.shape[0], dtype=np.float32)
    linear(u, w2t, b2, v, False)
    layer_norm_affine(v, g2, be2)
    for i in range(v.shape[0]):
        v[i] = elu(v[i])
    logits = np.empty(b3.shape[0], dtype=np.float32)
    linear(v, w3t, b3, logits, False)
    best = 0
    for a in range(1, logits.shape[0]):
        if logits[a] > logits[best]:
            best = a
    return best


@njit(cache=True, nogil=True)
def _imagine(h0, z0, a0, steps, classes, unimix, step_w, prior_w, actor_w, hs, zs, acts, raws):
    """``steps`` prior steps from (h0, z0, a0) with the actor's modes: hs (steps, D), zs
    (steps, G), acts (steps,), raws (steps, G*C): each prior's raw logits (for
    :func:`_mean_entropy`, evaluated only where asked: it costs ~2 exp per logit)."""
    groups = z0.shape[0]
    h = h0.copy()
    z = z0.copy()
    a = a0
    for k in range(steps):
        _step_deter(h, z, a, classes, *step_w, hs[k])
        h[:] = hs[k]
        _mlp1(h, *prior_w, raws[k])
        # the mode: log((1 - u) softmax + u / C) is increasing in the raw logit
        _argmax_rows(raws[k].reshape(groups, classes), zs[k])
        z[:] = zs[k]
        a = _actor(h, z, classes, *actor_w)
        acts[k] = a


@njit(cache=True, nogil=True)
def _mean_entropy(raw, groups, classes, unimix):
    """Mean entropy (nats) over the groups of the prior with raw logits ``raw`` (G*C,)."""
    logp = np.empty((groups, classes), dtype=np.float32)
    _log_probs(raw, groups, classes, unimix, logp)
    s = 0.0
    for g in range(groups):
        for c in range(classes):
            s -= np.exp(logp[g, c]) * logp[g, c]
    return s / groups


@njit(cache=True, nogil=True)
def _encode(x, w1, b1, w2, b2, w3, b3, w4, b4, a1, a2, a3, a4, out_wt, out_b, out):
    """The conv encoder: x (3, 64, 64) float32 in [-0.5, 0.5] -> out (embed,)."""
    conv2d_elu(x, w1, b1, 4, 2, 1, a1)
    conv2d_elu(a1, w2, b2, 4, 2, 1, a2)
    conv2d_elu(a2, w3, b3, 4, 2, 1, a3)
    conv2d_elu(a3, w4, b4, 4, 2, 1, a4)
    linear(a4.ravel(), out_wt, out_b, out, False)  # torch flattens (channel, y, x)


class FastEncoder:
    """C-JEPA's image encoder E(o_t) for one image as one numba call (weights copied)."""

    def __init__(self, model: CJEPA):
        convs = [m for m in model.encoder.convs if isinstance(m, torch.nn.Conv2d)]
        self._w = []
        size = 64
        acts = []
        for conv in convs:
            self._w += [f32(conv.weight).reshape(conv.out_channels, -1), f32(conv.bias)]
            size //= 2
            acts.append(np.zeros((conv.out_channels, size, size), np.float32))
        self._acts = acts
        self._out = (transposed(model.encoder.out), f32(model.encoder.out.bias))
        self.embed = model.cfg.embed

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """uint8 (64, 64, 3) image -> (embed,) float32."""
        x = np.ascontiguousarray(normalize(obs), dtype=np.float32)
        out = np.empty(self.embed, dtype=np.float32)
        _encode(x, *self._w, *self._acts, *self._out, out)
        return out


class FastRSSM:
    """The deterministic-latent C-JEPA step functions of one model (weights copied)."""

    def __init__(self, model: CJEPA):
        c = model.cfg
        self.cfg = c
        rssm = model.rssm
        self.unimix = np.float32(c.unimix)
        self.step_w = (
            transposed(rssm.inp[0]),
            f32(rssm.inp[0].bias),
            f32(rssm.inp[1].weight),
            f32(rssm.inp[1].bias),
            transposed(rssm.cell.lin),
            f32(rssm.cell.norm.weight),
            f32(rssm.cell.norm.bias),
        )
        self.prior_w = self._mlp1(rssm.prior_net)
        self.post_w = self._mlp1(rssm.post_net)
        a = model.actor
        self.actor_w = (
            transposed(a[0]),
            f32(a[0].bias),
            f32(a[1].weight),
            f32(a[1].bias),
            transposed(a[3]),
            f32(a[3].bias),
            f32(a[4].weight),
            f32(a[4].bias),
            transposed(a[6]),
            f32(a[6].bias),
        )

    @staticmethod
    def _mlp1(m):
        return (transposed(m[0]), f32(m[0].bias), f32(m[1].weight), f32(m[1].bias), transposed(m[3]), f32(m[3].bias))

    def step_deter(self, h: np.ndarray, z_idx: np.ndarray, action: int) -> np.ndarray:
        out = np.empty(self.cfg.deter, dtype=np.float32)
        _step_deter(h, z_idx, int(action), self.cfg.classes, *self.step_w, out)
        return out

    def prior(self, h: np.ndarray) -> np.ndarray:
        """log-probabilities (G, C) of p(z | h)."""
        logp = np.empty((self.cfg.groups, self.cfg.classes), dtype=np.float32)
        _prior(h, self.cfg.groups, self.cfg.classes, self.unimix, *self.prior_w, logp)
        return logp

    def posterior(self, h: np.ndarray, x: np.ndarray) -> np.ndarray:
        """log-probabilities (G, C) of q(z | h, x) for the image embedding x (E,)."""
        logp = np.empty((self.cfg.groups, self.cfg.classes), dtype=np.float32)
        _prior(
            np.concatenate([h, x]).astype(np.float32),
            self.cfg.groups,
            self.cfg.classes,
            self.unimix,
            *self.post_w,
            logp,
        )
        return logp

    def act(self, h: np.ndarray, z_idx: np.ndarray) -> int:
        return int(_actor(h, z_idx, self.cfg.classes, *self.actor_w))

    def imagine(self, h: np.ndarray, z_idx: np.ndarray, action: int, steps: int):
        """(hs (steps, D) float32, zs (steps, G) int64, actions (steps,) int64, the first
        prior's mean entropy (nats))."""
        hs, zs, acts, raws = self.imagine_raw(h, z_idx, action, steps)
        return hs, zs, acts, self.entropy(raws[0]) if steps > 0 else 0.0

    def imagine_raw(self, h: np.ndarray, z_idx: np.ndarray, action: int, steps: int):
        """As :meth:`imagine`, with each prior's raw logits raws (steps, G*C) float32 in
        place of the entropy (see :meth:`entropy`)."""
        c = self.cfg
        hs = np.empty((steps, c.deter), dtype=np.float32)
        zs = np.empty((steps, c.groups), dtype=np.int64)
        acts = np.empty(steps, dtype=np.int64)
        raws = np.empty((steps, c.groups * c.classes), dtype=np.float32)
        _imagine(
            h,
            z_idx,
            int(action),
            int(steps),
            c.classes,
            self.unimix,
            self.step_w,
            self.prior_w,
            self.actor_w,
            hs,
            zs,
            acts,
            raws,
        )
        return hs, zs, acts, raws

    def log_probs(self, raw: np.ndarray) -> np.ndarray:
        """log-probabilities (G, C) of the prior with raw logits ``raw`` (G*C,): equal to
        :meth:`prior` of the h that gave them (the same float32 operations)."""
        logp = np.empty((self.cfg.groups, self.cfg.classes), dtype=np.float32)
        _log_probs(raw, self.cfg.groups, self.cfg.classes, self.unimix, logp)
        return logp

    def entropy(self, raw: np.ndarray) -> float:
        """Mean entropy (nats) over the groups of a prior given its raw logits (G*C,)."""
        return float(_mean_entropy(raw, self.cfg.groups, self.cfg.classes, self.unimix))


@njit(cache=True, nogil=True)
def same_state(h1, z1, h2, z2) -> bool:
    """h1 == h2 and z1 == z2 element for element (equal shapes assumed; NaN != NaN)."""
    if h1.shape[0] != h2.shape[0] or z1.shape[0] != z2.shape[0]:
        return False
    for i in range(h1.shape[0]):
        if h1[i] != h2[i]:
            return False
    for i in range(z1.shape[0]):
        if z1[i] != z2[i]:
            return False
    return True


def argmax_rows(logp: np.ndarray) -> np.ndarray:
    out = np.empty(logp.shape[0], dtype=np.int64)
    _argmax_rows(logp, out)
    return out


def onehot_indices(z: np.ndarray, groups: int, classes: int) -> np.ndarray | None:
    """Class indices (G,) of a one-hot (or all-zero: -1) flattened z (G*C,), or None when z
    is neither (then the caller falls back to PyTorch)."""
    zz = np.asarray(z, dtype=np.float32).reshape(groups, classes)
    idx = zz.argmax(-1)
    top = zz[np.arange(groups), idx]
    rest = zz.sum(-1) - top
    if np.any(np.abs(rest) > 1e-4) or np.any((np.abs(top - 1) > 1e-4) & (np.abs(top) > 1e-4)):
        return None
    return np.where(top > 0.5, idx, -1).astype(np.int64)
