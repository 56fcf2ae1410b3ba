"""Payloads, the per-packet outcome every link model returns, and the ideal link.

Payloads: the proposed method sends C-JEPA's 256-d image embedding x_t as float16 (4 096 bit);
the baselines send the 64x64 RGB image (98 304 bit); the ViT-token baseline 196 tokens x 128
float16 (401 408 bit). The downlink carries the action: one byte plus a 56-bit header (64 bit);
the proposed controller appends its imagined next 3 actions (9 bits inside the 64) for the
robot to run through a handover interruption.

The link models are registered in :mod:`rfwm.link.registry`: ``nr`` (the default, the 5G NR
link layer of :mod:`rfwm.link.nr`) and ``ideal``, kept for comparison:

Ideal link. The uplink sends the payload at the target power p_t the channel needs
(:func:`rfwm.link.power.required_power`: the serving AP's MRC Shannon rate reaches R_target,
clipped to [p_min, p_max]) at the achieved rate R_t = uplink_rate(g_t, p_t), so

    latency_ul = payload_bits / R_t        energy_ul = p_t * latency_ul  (J)

and a transmission slower than the 35 ms step is lost. The downlink sends the action from the
serving AP at a fixed 0.2 W over the reciprocal channel, latency 64 / uplink_rate(g_t, 0.2 W),
and is never lost. No packet errors, no retransmissions, no slots.

The controller learns g_t every step from an uplink sounding reference signal (a few
symbols, equal for every controller, not counted in the energy).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.link.handover import HandoverConfig
from rfwm.link.power import PowerConfig, required_power, uplink_rate

IMAGE_BITS = 64 * 64 * 3 * 8
LATENT_BITS = 256 * 16
VIT_TOKEN_BITS = 196 * 128 * 16
PAYLOAD_BITS = {"latent": LATENT_BITS, "image": IMAGE_BITS, "vit_tokens": VIT_TOKEN_BITS}
DOWNLINK_BITS = 64


@dataclass(frozen=True)
class LinkConfig:
    """The ideal link's constants: the AP's downlink power [W] and the delivery deadline [s]."""

    downlink_power_w: float = 0.2
    deadline_s: float = CONTROL_STEP_S  # a transmission slower than one control step is lost

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Transmission:
    """The outcome of one packet. ``power_w`` [W] over the band, ``rate_bps`` bits / latency,
    ``latency_s`` (inf when lost by the NR link), ``energy_j`` [J] spent. NR-link fields:
    ``mcs`` (-1 on the ideal link), ``tb_tx`` TB transmissions, ``tb_errors`` failed ones,
    ``retx`` HARQ retransmissions, ``bler`` the first transmission's TB error rate,
    ``sinr_eff_db`` the effective SINR at the MCS used."""

    power_w: float
    rate_bps: float
    latency_s: float
    energy_j: float
    delivered: bool
    mcs: int = -1
    tb_tx: int = 0
    tb_errors: int = 0
    retx: int = 0
    bler: float = 0.0
    sinr_eff_db: float = math.nan


def uplink(
    csi_serving: np.ndarray | None,
    payload_bits: int,
    power: PowerConfig = PowerConfig(),
    link: LinkConfig = LinkConfig(),
    power_w: float | None = None,
    gains: np.ndarray | None = None,
) -> Transmission:
    """One ideal uplink transmission of ``payload_bits`` on the serving site's CSI (M, K), at
    ``power_w`` = ``required_power(csi_serving, power)`` [W] (pass it when already known;
    likewise ``gains``, the CSI's :func:`rfwm.link.power.mrc_gains` (K,); with both, the CSI
    is not read)."""
    p = float(required_power(csi_serving, power)) if power_w is None else float(power_w)
    rate = float(uplink_rate(csi_serving, p, power, gains))
    latency = payload_bits / rate if rate > 0 else float("inf")
    delivered = latency <= link.deadline_s
    return Transmission(p, rate, latency, p * min(latency, link.deadline_s), delivered)


def downlink_latency_s(
    csi_serving: np.ndarray | None,
    power: PowerConfig = PowerConfig(),
    link: LinkConfig = LinkConfig(),
    gains: np.ndarray | None = None,
    bits: int = DOWNLINK_BITS,
) -> float:
    """Latency [s] of the ideal link's downlink message of ``bits`` (the action by default;
    ``gains`` as in :func:`uplink`)."""
    rate = float(uplink_rate(csi_serving, link.downlink_power_w, power, gains))
    return bits / rate if rate > 0 else float("inf")


class IdealLink:
    """The ideal link as a link model (same interface as :class:`rfwm.link.nr.NRLink`)."""

    name = "ideal"

    def __init__(
        self,
        power: PowerConfig = PowerConfig(),
        config: LinkConfig = LinkConfig(),
        handover: HandoverConfig = HandoverConfig(),
    ):
        self.power, self.cfg, self.handover = power, config, handover.validate()
        self.deadline_s = config.deadline_s

    def reset(self, seed: int) -> None:
        """Nothing random: every call is deterministic."""

    def config(self) -> dict:
        return {"model": self.name, **self.cfg.to_dict(), "handover": self.handover.to_dict()}

    def uplink(self, gains: np.ndarray, power_w: float, bits: int) -> Transmission:
        return uplink(None, bits, self.power, self.cfg, power_w=power_w, gains=gains)

    def downlink(self, gains: np.ndarray, bits: int) -> Transmission:
        latency = downlink_latency_s(None, self.power, self.cfg, gains, bits)
        return Transmission(self.cfg.downlink_power_w, bits / latency, latency, 0.0, True)
