"""CSI, target power and serving AP along a drive of the reference trajectory."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfwm.experiments.scenarios import Scenario
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError
from rfwm.link.power import PowerConfig, select_serving, site_gains_db, target_power
from rfwm.sim_bridge.radio.atlas import ChannelAtlas
from rfwm.sim_bridge.scene.road import Road


def reference_drive(
    road: Road, speed: float, laps: float = 1.0, dt: float = CONTROL_STEP_S, start_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Steady drive along the centre line: times ``(T,)`` [s] and poses ``(T, 3)`` (x, y, yaw)."""
    if not speed > 0:
        raise InputError(f"speed must be > 0 m/s, got {speed}")
    if not laps > 0:
        raise InputError(f"laps must be > 0, got {laps}")
    n = int(np.ceil(laps * road.length / (speed * dt)))
    t = np.arange(n) * dt
    xy, yaw = road.point_at(start_s + speed * t)
    return t, np.column_stack([xy, yaw])


@dataclass
class ChannelTrace:
    """Synchronised per-step channel quantities: ``csi`` (T, S, M, K) complex64,
    ``poses`` (T, 3), ``times`` (T,) [s], ``target_power`` (T,) [W], ``serving`` (T,) int,
    ``site_gain_db`` (T, S) mean MRC gain per site [dB]."""

    csi: np.ndarray
    poses: np.ndarray
    times: np.ndarray
    target_power: np.ndarray
    serving: np.ndarray
    site_gain_db: np.ndarray
    carrier_hz: float

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "csi": self.csi,
            "poses": self.poses,
            "times": self.times,
            "target_power": self.target_power,
            "serving_ap": self.serving,
            "site_gain_db": self.site_gain_db,
            "carrier_hz": np.asarray(self.carrier_hz),
        }


def channel_trace(
    atlas: ChannelAtlas, scenario: Scenario, times: np.ndarray, poses: np.ndarray, power: PowerConfig = PowerConfig()
) -> ChannelTrace:
    csi = atlas.csi(poses[:, :2])
    gains = site_gains_db(csi)
    serving = select_serving(gains, scenario.serving_policy, scenario.fixed_site)
    p = target_power(csi, serving, power)
    return ChannelTrace(
        csi=csi,
        poses=poses,
        times=times,
        target_power=p,
        serving=serving,
        site_gain_db=gains.astype(np.float32),
        carrier_hz=scenario.radio.carrier_hz,
    )
