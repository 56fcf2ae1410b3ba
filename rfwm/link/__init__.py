"""The wireless link of the closed loop: the transmit power a channel needs
(:mod:`rfwm.link.power`), the per-transmission link model (:mod:`rfwm.link.model`) and the
uplink schedulers that decide transmit or skip (:mod:`rfwm.link.scheduling`)."""

from rfwm.link.model import PAYLOAD_BITS, LinkConfig, Transmission, downlink_latency_s, uplink
from rfwm.link.power import PowerConfig, required_power, target_power, uplink_rate
from rfwm.link.scheduling import AlwaysTransmit, PredictiveScheduler, SchedulerConfig

__all__ = [
    "PAYLOAD_BITS",
    "LinkConfig",
    "Transmission",
    "downlink_latency_s",
    "uplink",
    "PowerConfig",
    "required_power",
    "target_power",
    "uplink_rate",
    "AlwaysTransmit",
    "PredictiveScheduler",
    "SchedulerConfig",
]
