"""Link model of the closed loop: payloads, rates, latency and energy per transmission.

Uplink. When the scheduler transmits (rho_t = 1) the robot sends its payload at the
target power p_t the channel needs (:func:`rfwm.link.power.required_power`, which makes
the serving AP's MRC rate reach the target rate R_target, clipped to [p_min, p_max]). The
achieved rate is R_t = uplink_rate(g_t, p_t) (= R_target unless p_t was clipped), so

    latency_ul = payload_bits / R_t        energy_ul = p_t * latency_ul  (J; P_i * dt_i)

A transmission whose latency exceeds the control step (35 ms) is lost (the controller
acts on imagination / holds the last command). Payloads: the proposed method sends
C-JEPA's 256-d image embedding x_t as float16 (4 096 bit); the baselines send the 64x64
RGB image (98 304 bit); the ViT-token baseline 196 tokens x 128 float16 (401 408 bit).

Downlink. The action (one byte plus a 56-bit header, 64 bit) from the serving AP at a
fixed 0.2 W over the reciprocal channel: latency_dl = 64 / uplink_rate(g_t, 0.2 W).
Propagation (< 0.1 us over 10 m) and processing are left out of both latencies.

Handover (E3). When the serving AP changes, the link is interrupted for
``handover_interruption_s`` (100 ms, ~3 control steps; a typical break-before-make
handover): uplink transmissions in that time are lost, and the downlink is down too, so
the robot runs the short action plan the last downlink carried (the proposed controller
appends its imagined next 3 actions, 9 bits inside the 64-bit message) or, for the
baselines, repeats the last action.

The controller learns g_t every step from an uplink sounding reference signal (a few
symbols, equal for every controller, not counted in the energy).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.link.power import PowerConfig, required_power, uplink_rate

IMAGE_BITS = 64 * 64 * 3 * 8
LATENT_BITS = 256 * 16
VIT_TOKEN_BITS = 196 * 128 * 16
PAYLOAD_BITS = {"latent": LATENT_BITS, "image": IMAGE_BITS, "vit_tokens": VIT_TOKEN_BITS}


@dataclass(frozen=True)
class LinkConfig:
    downlink_bits: int = 64
    downlink_power_w: float = 0.2
    deadline_s: float = CONTROL_STEP_S  # a transmission slower than one control step is lost
    handover_interruption_s: float = 0.1

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Transmission:
    power_w: float
    rate_bps: float
    latency_s: float
    energy_j: float
    delivered: bool


def uplink(
    csi_serving: np.ndarray,
    payload_bits: int,
    power: PowerConfig = PowerConfig(),
    link: LinkConfig = LinkConfig(),
    power_w: float | None = None,
    gains: np.ndarray | None = None,
) -> Transmission:
    """One uplink transmission of ``payload_bits`` on the serving site's CSI (M, K), at
    ``power_w`` = ``required_power(csi_serving, power)`` [W] (pass it when already known;
    likewise ``gains``, the CSI's :func:`rfwm.link.power.mrc_gains` (K,))."""
    p = float(required_power(csi_serving, power)) if power_w is None else float(power_w)
    rate = float(uplink_rate(csi_serving, p, power, gains))
    latency = payload_bits / rate if rate > 0 else float("inf")
    delivered = latency <= link.deadline_s
    return Transmission(p, rate, latency, p * min(latency, link.deadline_s), delivered)


def downlink_latency_s(
    csi_serving: np.ndarray,
    power: PowerConfig = PowerConfig(),
    link: LinkConfig = LinkConfig(),
    gains: np.ndarray | None = None,
) -> float:
    """Latency [s] of the downlink action message (``gains`` as in :func:`uplink`)."""
    rate = float(uplink_rate(csi_serving, link.downlink_power_w, power, gains))
    return link.downlink_bits / rate if rate > 0 else float("inf")
