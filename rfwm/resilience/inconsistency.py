"""Latent inconsistency (eq. latent_inconsistency) and the change detector built on it.

Delta_t = sum_k alpha_k || z_hat_{t+k|t} - z_{t+k} ||_2, k = 1..K, with z C-JEPA's
stochastic state: by default its one-hot sample (the deterministic mode the controller
feeds forward; ||.|| is then sqrt(2 x the number of groups whose class differs)), or with
``latent="probs"`` the categorical probability vectors. z_hat is the open-loop imagination
(prior, fed forward with its modes) from the state at t-K with the executed actions,
compared with the observed posteriors of t-K+1..t; steps without a delivered observation
(skipped uplinks) drop out and the remaining weights are rescaled to sum to sum(alpha).

The decision: a single large Delta_t also happens nominally (bends, the first second after
a reset), while a perception change raises Delta_t persistently. The detector therefore
runs a one-sided CUSUM on Delta_t, S_t = max(0, S_{t-1} + Delta_t - mu_0 - kappa), and fires
when S_t >= delta; mu_0 (the nominal mean), kappa (slack) and delta are calibrated on
nominal runs (``rfwm calibrate-detector``). ``statistic="delta"`` fires on Delta_t >= delta
directly instead.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from rfwm.resilience.config import LATENTS, STATISTICS, DetectorConfig, default_alpha  # noqa: F401


def latent_inconsistency(z_hat: np.ndarray, z: np.ndarray, alpha: np.ndarray) -> float:
    """Eq. latent_inconsistency: ``z_hat``, ``z`` (K, S), ``alpha`` (K,) -> Delta."""
    z_hat, z, alpha = np.asarray(z_hat, np.float64), np.asarray(z, np.float64), np.asarray(alpha, np.float64)
    if z_hat.shape != z.shape or z.ndim != 2 or alpha.shape != (z.shape[0],):
        raise ValueError(f"expected z_hat, z (K, S) and alpha (K,), got {z_hat.shape}, {z.shape}, {alpha.shape}")
    return float(np.sum(alpha * np.linalg.norm(z_hat - z, axis=1)))


@torch.no_grad()
def imagined_latents(
    model, h: torch.Tensor, z: torch.Tensor, actions: torch.Tensor, latent: str = "mode"
) -> torch.Tensor:
    """z_hat_{t+k|t}, k = 1..K, from (h_t, z_t) (B, D), (B, S) and one-hot actions
    a_t..a_{t+K-1} (K, B, A) -> (K, B, S): the RSSM's deterministic prior rollout, as its
    one-hot modes or prior probabilities."""
    hs, zs = model.rssm.imagine(h, z, actions, deterministic=True)
    return zs if latent == "mode" else model.rssm.prior(hs).exp().flatten(-2)


@torch.no_grad()
def filtered_latents(
    model, h: torch.Tensor, z: torch.Tensor, actions: torch.Tensor, embeds: torch.Tensor, latent: str = "mode"
):
    """Posterior filtering of K observations from (h, z) (B, D), (B, S): ``actions`` (K, B, A)
    are a_{t..t+K-1}, ``embeds`` (K, B, E) the encoder outputs of o_{t+1..t+K}. Returns z
    (K, B, S) (one-hot modes or posterior probabilities) and the final state (h, z one-hot)."""
    firsts = torch.zeros(actions.shape[:2], dtype=torch.bool)
    hs, zs, _, posts = model.rssm.observe(embeds, actions, firsts, state=(h, z), deterministic=True)
    seen = zs if latent == "mode" else posts.exp().flatten(-2)
    return seen, hs[-1], zs[-1]


class InconsistencyDetector:
    """Keeps the last K+1 controller states; each step evaluates Delta_t and the statistic.

    ``push(h, z, post_probs, action, observed)`` after step t: the state (h_t, z_t) (1, D),
    (1, S) after observing or imagining, the posterior probabilities (1, S) of o_t, the
    one-hot action a_t (1, A) the robot executed and whether o_t was delivered. Returns
    Delta_t (NaN while undefined); ``statistic`` holds S_t (or Delta_t) and ``fired``
    whether it reached the threshold; ``since_change`` counts the steps since S was last 0
    (CUSUM's change-point estimate; K for ``statistic="delta"``).
    """

    def __init__(self, model, cfg: DetectorConfig = DetectorConfig()):
        self.model, self.cfg = model, cfg
        self.alpha = cfg.weights()
        self.reset()

    def reset(self, warmup: bool = True) -> None:
        """Forget the window and the statistic; ``warmup`` also restarts the warm-up."""
        self.states: deque = deque(maxlen=max(self.cfg.history, self.cfg.window) + 1)
        self.statistic = 0.0
        self.fired = False
        self.since_change = 0
        if warmup:
            self.steps = 0

    def push(self, h, z, post_probs, action, observed: bool) -> float:
        seen = None
        if observed:
            seen = (z if self.cfg.latent == "mode" else post_probs).clone()
        self.states.append((h.clone(), z.clone(), seen, action.clone()))
        self.steps += 1
        d = self.delta()
        self.fired = False
        if self.steps > self.cfg.warmup and np.isfinite(d):
            if self.cfg.statistic == "cusum":
                self.statistic = max(0.0, self.statistic + d - self.cfg.mu0 - self.cfg.kappa)
                self.since_change = 0 if self.statistic == 0.0 else self.since_change + 1
            else:
                self.statistic = d
                self.since_change = self.cfg.window
            self.fired = self.statistic >= self.cfg.threshold
        return d

    def window(self, steps: int | None = None):
        """The last ``steps`` (default K) transitions: (anchor h, anchor z, actions
        (steps, 1, A), observed z [(1, S) or None] * steps); fewer if not stored."""
        n = min(self.cfg.window if steps is None else steps, len(self.states) - 1)
        s = list(self.states)[-(n + 1) :]
        return s[0][0], s[0][1], torch.stack([e[3] for e in s[:-1]]), [e[2] for e in s[1:]]

    def delta(self) -> float:
        K = self.cfg.window
        if len(self.states) < K + 1:
            return float("nan")
        h0, z0, actions, seen_z = self.window()
        seen = [k for k, v in enumerate(seen_z) if v is not None]
        if len(seen) < min(self.cfg.min_observed, K):
            return float("nan")
        z_hat = imagined_latents(self.model, h0, z0, actions, self.cfg.latent)[:, 0]
        z = torch.stack([seen_z[k][0] for k in seen])
        a = self.alpha[seen] * (self.alpha.sum() / self.alpha[seen].sum())
        return latent_inconsistency(z_hat[seen].numpy(), z.numpy(), a)


def cusum(deltas: np.ndarray, mu0: float, kappa: float, warmup: int = 0) -> np.ndarray:
    """The detector's statistic over a run's Delta_t trace (T,) (NaN = undefined, carried
    over), judged from step ``warmup`` on: S_t = max(0, S_{t-1} + Delta_t - mu0 - kappa)."""
    out = np.zeros(len(deltas))
    s = 0.0
    for t, d in enumerate(np.asarray(deltas, np.float64)):
        if t >= warmup and np.isfinite(d):
            s = max(0.0, s + d - mu0 - kappa)
        out[t] = s
    return out
