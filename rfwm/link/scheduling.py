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

   ``rule="renewal"`` replaces the margin by the price of an early uplink: transmitting
   k steps early also starts the next wait k steps early, which costs about ``lambda * k``
   with ``lambda = mean(p) / (max_skips + 1)`` the energy per step of waiting for rule 1
   (``mean(p)``: an exponential average of p_t over ~50 steps). It transmits now iff
   ``p_t <= min_k (p_hat_{t+k|t} - lambda * k)``, the relative-value test of the long-run
   energy per step, so an early uplink must save more than the extra uplinks it causes.

The always-transmit schedule (rho_t = 1) is ``AlwaysTransmit``; a fixed period (transmit
every k-th step, nothing else) is ``PeriodicScheduler``.

:data:`SCHEDULERS` names every schedule ``rfwm closed-loop --scheduler`` offers. Four of
them run the rule above and differ only in where the forecast ``p_hat`` comes from
(:mod:`rfwm.link.forecasters`): ``predictive`` (W-JEPA), ``last-value`` (p_hat = p_t),
``linear-ar`` (an autoregressive fit of log p_t's own history) and ``oracle`` (the true
future p_t of the simulator); ``periodic`` and ``always`` use no forecast.

Example::

    s = PredictiveScheduler(SchedulerConfig(max_skips=2))
    rho, reason = s.decide(p_now=1e-3, p_hat=np.array([2e-3, 2e-3, 2e-3]))   # True, "cheapest"
    s.record(rho)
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
    # rule 4: "margin" (the margin above) or "renewal" (the price of an early uplink)
    rule: str = "margin"

    def validate(self) -> "SchedulerConfig":
        if not (0 <= self.min_skips <= self.max_skips):
            raise InputError(f"need 0 <= min_skips <= max_skips, got {self.min_skips}, {self.max_skips}")
        if not self.margin > -1:
            raise InputError(f"margin must be > -1, got {self.margin}")
        if self.rule not in RULES:
            raise InputError(f"rule must be one of {', '.join(RULES)}, got {self.rule!r}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


#: rule 4's forms (``--rule``)
RULES = ("margin", "renewal")
RENEWAL_AVERAGE = 0.02  # weight of the newest p_t in the renewal rule's mean power (~50 steps)

#: ``--scheduler`` names: the rule with a forecast source, or a schedule without one
SCHEDULERS = ("predictive", "last-value", "linear-ar", "oracle", "periodic", "always")
#: the schedules that run the rule above (they differ in the forecast they are given)
FORECAST_SCHEDULERS = ("predictive", "last-value", "linear-ar", "oracle")


class PredictiveScheduler:
    """Stateful rho_t decisions; call :meth:`decide` once per step, then :meth:`record`."""

    def __init__(self, cfg: SchedulerConfig = SchedulerConfig()):
        self.cfg = cfg.validate()
        self.reset()

    def reset(self) -> None:
        self.skips = self.cfg.max_skips  # the first step always transmits
        self.mean_power = None  # the renewal rule's running mean of p_t [W]

    def decide(self, p_now: float, p_hat: np.ndarray, uncertainty: float = 0.0) -> tuple[bool, str]:
        """-> (rho_t, reason); ``p_hat`` (H,) predicted powers for t+1..t+H [W]."""
        c = self.cfg
        if c.rule == "renewal":
            m = self.mean_power
            self.mean_power = p_now if m is None else m + RENEWAL_AVERAGE * (p_now - m)
        if self.skips >= c.max_skips:
            return True, "max_skips"
        if c.uncertainty_threshold is not None and uncertainty > c.uncertainty_threshold:
            return True, "uncertainty"
        if self.skips < c.min_skips:
            return False, "min_skips"
        left = c.max_skips - self.skips
        ahead = np.asarray(p_hat, dtype=np.float64)[:left]
        if ahead.size == 0:
            return True, "cheapest"
        if c.rule == "renewal":
            price = self.mean_power / (c.max_skips + 1) * np.arange(1, ahead.size + 1)
            cheapest = p_now <= float(np.min(ahead - price))
        else:
            cheapest = p_now <= (1.0 + c.margin) * float(ahead.min())
        return (True, "cheapest") if cheapest else (False, "defer")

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


class PeriodicScheduler:
    """Transmit every ``period``-th step and skip the rest (``period = 1``: always); the
    first step transmits. No forecast, no surprise rule: the fixed pattern the predictive
    schedules are measured against.

    Example::

        s = PeriodicScheduler(3)   # transmit at t = 0, 3, 6, ...
    """

    def __init__(self, period: int):
        if int(period) < 1:
            raise InputError(f"period must be >= 1, got {period}")
        self.period = int(period)
        self.reset()

    def reset(self) -> None:
        self.skips = self.period - 1

    def decide(self, p_now: float, p_hat=None, uncertainty: float = 0.0) -> tuple[bool, str]:
        return (True, "period") if self.skips >= self.period - 1 else (False, "skip")

    def record(self, transmitted: bool) -> None:
        # a lost packet is tried again at the next step, as under the rule above
        self.skips = 0 if transmitted else self.skips + 1
