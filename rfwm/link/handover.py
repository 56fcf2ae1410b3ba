"""Handover of the serving AP: the A3 event (neighbour better than serving by a hysteresis for
a time-to-trigger) and the interruption it causes.

Every constant is in :class:`HandoverConfig` with its source. The serving-site choice itself is
:class:`rfwm.link.power.ServingSelector`; the closed loop loses every packet (both directions)
inside the ``interruption_s`` that follows a change of serving AP.

Example::

    cfg = HandoverConfig()
    cfg.ttt_steps, cfg.interruption_steps       # (3, 2) at the 35 ms control step
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError

#: TimeToTrigger values of TS 38.331 (ReportConfigNR, ``TimeToTrigger``) [ms]
TIME_TO_TRIGGER_MS = (0, 40, 64, 80, 100, 128, 160, 256, 320, 480, 512, 640, 1024, 1280, 2560, 5120)


@dataclass(frozen=True)
class HandoverConfig:
    """A3-event handover and its interruption.

    * ``hysteresis_db``: A3 hysteresis (TS 38.331 ``hysteresis``, 0-15 dB in 0.5 dB steps): a
      neighbour must be this much stronger than the serving site.
    * ``time_to_trigger_ms``: the A3 entering condition must hold this long (TS 38.331
      ``timeToTrigger``; one of :data:`TIME_TO_TRIGGER_MS`). It is checked once per control
      step, so it lasts ``ceil(ttt / 35 ms)`` steps.
    * ``interruption_s``: handover interruption time of an intra-frequency FR1 handover to a
      known target cell, TS 38.133 Sec. 6.1.1.2.2: T_interrupt = T_search + T_IU +
      T_processing + T_delta + T_margin with T_search = 0 (known cell), T_IU = 10 ms PRACH
      association period + 10 ms, T_processing = 20 ms, T_delta = T_rs = 20 ms (SSB period),
      T_margin = 2 ms: 62 ms, i.e. 2 control steps in which nothing is delivered either way.
    """

    hysteresis_db: float = 3.0
    time_to_trigger_ms: int = 100
    interruption_s: float = 0.062

    def validate(self) -> "HandoverConfig":
        if not (0.0 <= self.hysteresis_db <= 15.0 and math.isfinite(self.hysteresis_db)):
            raise InputError(f"handover hysteresis: expected 0-15 dB, got {self.hysteresis_db}")
        if self.time_to_trigger_ms not in TIME_TO_TRIGGER_MS:
            raise InputError(
                f"handover time-to-trigger: expected one of {TIME_TO_TRIGGER_MS} ms, got {self.time_to_trigger_ms}"
            )
        if not (0.0 <= self.interruption_s <= 1.0):
            raise InputError(f"handover interruption: expected 0-1 s, got {self.interruption_s}")
        return self

    @property
    def ttt_steps(self) -> int:
        """Consecutive control steps the A3 condition must hold (>= 1: a step's own measurement)."""
        return max(1, math.ceil(self.time_to_trigger_ms * 1e-3 / CONTROL_STEP_S - 1e-9))

    @property
    def interruption_steps(self) -> int:
        """Control steps after a handover in which every packet is lost."""
        return math.ceil(self.interruption_s / CONTROL_STEP_S - 1e-9)

    def to_dict(self) -> dict:
        return asdict(self)
