"""Power forecasts for the scheduler's rule, other than W-JEPA's: the ablations of
``rfwm closed-loop --scheduler``.

Each forecaster sees what the controller knows at step t (the target powers p_0..p_t it
learned from the uplink soundings) and returns p_hat_{t+1..t+H|t} in W, shape (H,):

* :class:`LastValueForecaster`: p_hat = p_t (the channel is assumed frozen);
* :class:`LinearARForecaster`: an AR(``order``) model of log p, least-squares fitted on
  the last ``window`` steps at every step and iterated H steps ahead;
* :class:`OracleForecaster`: the true future p_t, from the simulator stepped ahead on the
  actions the controller plans and then put back (see
  :meth:`rfwm.sim_bridge.robot.env.RoadLoopEnv.future_target_powers`): the bound any
  forecast can reach with the same rule.

Example::

    f = LinearARForecaster(horizon=4)
    f.reset()
    for p in powers:                 # one per step
        p_hat = f.forecast(p)        # (4,) W
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from rfwm.infra.errors import InputError


@dataclass(frozen=True)
class ARConfig:
    """The linear-AR forecast: ``order`` lags of log p fitted on the last ``window`` steps."""

    order: int = 3
    window: int = 64

    def validate(self) -> "ARConfig":
        if not (1 <= self.order and self.window >= 2 * self.order + 2):
            raise InputError(f"need order >= 1 and window >= 2 * order + 2, got {self.order}, {self.window}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


class LastValueForecaster:
    """p_hat_{t+k|t} = p_t for k = 1..horizon."""

    def __init__(self, horizon: int):
        self.horizon = max(int(horizon), 1)

    def reset(self) -> None:
        pass

    def forecast(self, p_now: float) -> np.ndarray:
        return np.full(self.horizon, float(p_now))


class LinearARForecaster:
    """AR(order) on log p with an intercept, refitted on the last ``window`` values at every
    step; until ``2 * order + 2`` values are known it forecasts the last value."""

    def __init__(self, horizon: int, cfg: ARConfig = ARConfig()):
        self.horizon = max(int(horizon), 1)
        self.cfg = cfg.validate()
        self.reset()

    def reset(self) -> None:
        self.history: list[float] = []

    def forecast(self, p_now: float) -> np.ndarray:
        c = self.cfg
        self.history.append(float(np.log(max(p_now, 1e-30))))
        if len(self.history) > c.window:
            del self.history[0]
        y = np.asarray(self.history)
        if y.size < 2 * c.order + 2:
            return np.full(self.horizon, float(p_now))
        # rows: [1, y_{i-1}, .., y_{i-order}] -> y_i
        lags = np.stack([y[c.order - j - 1 : y.size - j - 1] for j in range(c.order)], axis=1)
        design = np.hstack([np.ones((lags.shape[0], 1)), lags])
        coef, *_ = np.linalg.lstsq(design, y[c.order :], rcond=None)
        recent = list(y[-c.order :][::-1])  # y_t, y_{t-1}, ..
        out = np.empty(self.horizon)
        for k in range(self.horizon):
            nxt = float(coef[0] + np.dot(coef[1:], recent))
            out[k] = nxt
            recent = [nxt] + recent[:-1]
        lo, hi = y.min() - 1.0, y.max() + 1.0  # an unstable fit must not forecast absurd powers
        return np.exp(np.clip(out, lo, hi))


class OracleForecaster:
    """The true p_{t+1..t+horizon} of ``env`` (a
    :class:`rfwm.sim_bridge.robot.env.RoadLoopEnv`) on the planned actions."""

    def __init__(self, env, horizon: int):
        self.env = env
        self.horizon = max(int(horizon), 1)

    def reset(self) -> None:
        pass

    def forecast(self, actions) -> np.ndarray:
        """``actions``: a_t, a_{t+1}, .. the robot is expected to run (at least ``horizon``)."""
        return self.env.future_target_powers(list(actions)[: self.horizon])
