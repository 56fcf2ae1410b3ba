"""Power-prediction baselines on the same held-out steps as W-JEPA.

* last value: p_hat_{t+k|t} = p_t.
* linear AR: p_hat_{t+k|t} = w_k . [p_t, p_{t-1}, .., p_{t-P+1}, 1], one least-squares fit
  per horizon k (direct multi-step) on the training episodes; history before the episode
  start repeats p_0. The order P is chosen on the validation episodes (never the test laps).
"""

from __future__ import annotations

import numpy as np

from rfwm.infra.errors import InputError

AR_ORDERS = (1, 2, 4, 8, 16)


def _history(p: np.ndarray, order: int) -> np.ndarray:
    """(T,) -> (T, order + 1): [p_t, p_{t-1}, ..., 1] with edge padding."""
    pad = np.concatenate([np.full(order - 1, p[0]), p])
    cols = [pad[order - 1 - j : order - 1 - j + p.shape[0]] for j in range(order)]
    return np.stack(cols + [np.ones_like(p)], 1)


def fit_linear_ar(series: list[np.ndarray], order: int, horizon: int) -> np.ndarray:
    """Least-squares coefficients (H, order + 1) for k = 1..H."""
    if not series:
        raise InputError("linear AR needs at least one training power series")
    W = np.zeros((horizon, order + 1))
    for k in range(1, horizon + 1):
        X = np.concatenate([_history(p, order)[:-k] for p in series if p.shape[0] > k])
        y = np.concatenate([p[k:] for p in series if p.shape[0] > k])
        W[k - 1] = np.linalg.lstsq(X, y, rcond=None)[0]
    return W


def predict_linear_ar(p: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """Predictions (T, H) of p_{t+k} from the history up to t (same convention as W-JEPA)."""
    return _history(np.asarray(p, np.float64), coef.shape[1] - 1) @ coef.T


def predict_last_value(p: np.ndarray, horizon: int) -> np.ndarray:
    return np.repeat(np.asarray(p, np.float64)[:, None], horizon, 1)


def horizon_errors(p: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Absolute errors |p_hat_{t+k|t} - p_{t+k}| for the starts t with t+H inside: (T-H, H)."""
    H = pred.shape[1]
    n = p.shape[0] - H
    if n <= 0:
        return np.zeros((0, H))
    idx = np.arange(n)[:, None] + np.arange(1, H + 1)[None, :]
    return np.abs(pred[:n] - p[idx])


def select_ar(train: list[np.ndarray], val: list[np.ndarray], horizon: int) -> tuple[int, np.ndarray]:
    """The order with the lowest validation L_P at the last horizon, and its coefficients
    (fitted on ``train`` only)."""
    best = None
    for order in AR_ORDERS:
        coef = fit_linear_ar(train, order, horizon)
        err = np.concatenate([horizon_errors(p, predict_linear_ar(p, coef)) for p in val]) if val else None
        score = float(err[:, -1].mean()) if err is not None and err.size else 0.0
        if best is None or score < best[0]:
            best = (score, order, coef)
    return best[1], best[2]
