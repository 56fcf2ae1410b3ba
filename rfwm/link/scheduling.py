"""Predictive uplink scheduling: decide rho_t (transmit or skip) from W-JEPA's power forecast.

The rule (all counts in 35 ms control steps; ``s`` = steps skipped since the last uplink):

1. ``s >= max_skips``                      -> transmit (bounded staleness: at most
   ``max_skips`` steps of imagination in a row);
2. C-JEPA's surprise at the last delivered observation, KL(posterior || prior) in nats,
   > ``uncertainty_threshold`` -> transmit (its prediction of the scene was off, so its
   imagination is not trusted until an observation is predicted well again);
3. ``s < min_skips``                        -> skip (at most one uplink per
   ``min_skips + 1`` steps: the controller imagines in between);
4. otherwise transmit now iff ``p_t <= (1 + margin) * min_{k <= max_skips - s} p_hat_{t+k|t}``
   (the lowest power W-JEPA predicts for the steps left before rule 1 forces a
   transmission); else defer. With the default margin of -0.1 the controller transmits
   early only when now is at least 10 % cheaper than every slot left, so in a flat channel
   it waits for rule 1.

The always-transmit schedule (rho_t = 1) is ``AlwaysTransmit``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from rfwm.infra.errors import InputError


@dataclass(frozen=True)
class SchedulerConfig:
    min_skips: int = 0
    max_skips: int = 2
    # < 0: transmit early only when now is clearly (10 %) cheaper than every predicted slot
    # left; picked on calibration seeds 10-11 of E1, not on the evaluation seeds
    margin: float = -0.1
    # 90th percentile of the shipped C-JEPA's surprise on a nominal always-transmit E1 lap
    uncertainty_threshold: float | None = 2.8

    def validate(self) -> "SchedulerConfig":
        if not (0 <= self.min_skips <= self.max_skips):
            raise InputError(f"need 0 <= min_skips <= max_skips, got {self.min_skips}, {self.max_skips}")
        if not self.margin > -1:
            raise InputError(f"margin must be > -1, got {self.margin}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


class PredictiveScheduler:
    """Stateful rho_t decisions; call :meth:`decide` once per step, then :meth:`record`."""

    def __init__(self, cfg: SchedulerConfig = SchedulerConfig()):
        self.cfg = cfg.validate()
        self.reset()

    def reset(self) -> None:
        self.skips = self.cfg.max_skips  # the first step always transmits

    def decide(self, p_now: float, p_hat: np.ndarray, uncertainty: float = 0.0) -> tuple[bool, str]:
        """-> (rho_t, reason); ``p_hat`` (H,) predicted powers for t+1..t+H [W]."""
        c = self.cfg
        if self.skips >= c.max_skips:
            return True, "max_skips"
        if c.uncertainty_threshold is not None and uncertainty > c.uncertainty_threshold:
            return True, "uncertainty"
        if self.skips < c.min_skips:
            return False, "min_skips"
        left = c.max_skips - self.skips
        ahead = np.asarray(p_hat, dtype=np.float64)[:left]
        if ahead.size == 0 or p_now <= (1.0 + c.margin) * float(ahead.min()):
            return True, "cheapest"
        return False, "defer"

    def record(self, transmitted: bool) -> None:
        self.skips = 0 if transmitted else self.skips + 1


class AlwaysTransmit:
    """rho_t = 1 at every step (the baselines and the 'always' reference)."""

    def reset(self) -> None:
        pass

    def decide(self, p_now: float, p_hat=None, uncertainty: float = 0.0) -> tuple[bool, str]:
        return True, "always"

    def record(self, transmitted: bool) -> None:
        pass
