"""Target uplink transmit power ``p_t`` and serving-AP selection.

The robot spreads power ``p`` [W] evenly over K subcarriers of a bandwidth B; the serving
AP combines its M antennas with MRC. Subcarrier k then sees

    SNR_k(p) = p * ||g_k||^2 / (k_B T B F L)

(``g_k`` (M,) the CSI of subcarrier k, ``k_B T B F`` the thermal noise over the band with
noise figure F, ``L`` a link margin for implementation losses). ``p_t`` is the smallest
power whose rate reaches the target,

    (B / K) * sum_k log2(1 + SNR_k(p_t)) = R_target,

clipped to ``[p_min, p_max]``. The rate is strictly increasing in p, so the root is found by
bisection on log p. The default target delivers one 64x64 RGB camera frame
(98 304 bit) within a 0.5 ms uplink slot (196.6 Mbit/s).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError

BOLTZMANN = 1.380649e-23


@dataclass(frozen=True)
class PowerConfig:
    """Constants of the target-power formula (see module docstring). Powers in W."""
    bandwidth_hz: float = 20e6
    target_rate_bps: float = 64 * 64 * 3 * 8 / 0.5e-3
    noise_figure_db: float = 9.0
    temperature_k: float = 290.0
    # Implementation, polarisation-mismatch, shadowing and body losses of a 12 cm-high antenna
    # on a robot chassis; with it p_t spans ~0.01-1 W on the default E1 lap.
    link_margin_db: float = 32.0
    p_min_w: float = 0.005
    p_max_w: float = 1.0

    @property
    def noise_power_w(self) -> float:
        """Thermal noise over the whole band including the noise figure [W]."""
        return BOLTZMANN * self.temperature_k * self.bandwidth_hz * 10 ** (self.noise_figure_db / 10)


def mrc_gains(csi: np.ndarray) -> np.ndarray:
    """Per-subcarrier MRC gain ``||g_k||^2``: ``(..., M, K)`` -> ``(..., K)`` float64."""
    c = np.asarray(csi)
    return np.sum(np.abs(c.astype(np.complex128)) ** 2, axis=-2)


def required_power(csi: np.ndarray, config: PowerConfig = PowerConfig(), clip: bool = True,
                   iterations: int = 100) -> np.ndarray:
    """Power [W] the robot needs towards one AP: CSI ``(..., M, K)`` -> ``(...)`` float64.

    A channel with no energy at all needs infinite power (``p_max`` after clipping).
    """
    c = np.asarray(csi)
    if c.ndim < 2 or c.shape[-1] < 1 or c.shape[-2] < 1:
        raise InputError(f"csi: expected shape (..., antennas, subcarriers), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise InputError("csi: contains NaN/Inf")
    n_sub = c.shape[-1]
    beta = mrc_gains(c) / (config.noise_power_w * 10 ** (config.link_margin_db / 10))   # SNR per watt
    need = config.target_rate_bps * n_sub / config.bandwidth_hz                         # sum_k log2(1+p b_k)
    lead = beta.shape[:-1]
    alive = np.any(beta > 0, axis=-1)
    # Bracket in log p: with every subcarrier as good as the best one the rate is at most
    # K log2(1 + p b_max), with only the best one it is at least log2(1 + p b_max).
    log_bmax = np.log(np.where(alive, beta.max(axis=-1, initial=0.0), 1.0))
    lo = np.log(np.expm1(need / n_sub * np.log(2.0))) - log_bmax - 1e-9
    hi = need * np.log(2.0) - log_bmax + 1.0
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        rate = np.sum(np.log2(1.0 + np.exp(mid)[..., None] * beta), axis=-1)
        above = rate >= need
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    p = np.where(alive, np.exp(hi), np.inf).reshape(lead)
    if clip:
        p = np.clip(p, config.p_min_w, config.p_max_w)
    return p


def uplink_rate(csi: np.ndarray, power_w: np.ndarray | float, config: PowerConfig = PowerConfig()) -> np.ndarray:
    """Achievable rate [bit/s] at power ``power_w``: CSI ``(..., M, K)`` -> ``(...)``."""
    c = np.asarray(csi)
    beta = mrc_gains(c) / (config.noise_power_w * 10 ** (config.link_margin_db / 10))
    p = np.asarray(power_w, dtype=np.float64)[..., None]
    return config.bandwidth_hz / c.shape[-1] * np.sum(np.log2(1.0 + p * beta), axis=-1)


def site_gains_db(csi: np.ndarray) -> np.ndarray:
    """Mean MRC gain per AP site in dB: ``(..., S, M, K)`` -> ``(..., S)``."""
    g = mrc_gains(csi).mean(axis=-1)
    with np.errstate(divide="ignore"):
        return 10 * np.log10(g)


def select_serving(gains_db: np.ndarray, policy: str = "fixed", fixed_site: int = 0,
                   hysteresis_db: float = 3.0) -> np.ndarray:
    """Serving AP index per step from site gains ``(T, S)`` [dB] -> ``(T,)`` int.

    ``fixed``: always ``fixed_site`` (training conditions). ``strongest``: start on the
    strongest site and hand over only when another site is ``hysteresis_db`` stronger.
    """
    g = np.asarray(gains_db, dtype=np.float64)
    if g.ndim != 2:
        raise InputError(f"gains_db: expected (T, S), got {g.shape}")
    if policy == "fixed":
        if not 0 <= fixed_site < g.shape[1]:
            raise InputError(f"fixed_site must be in [0, {g.shape[1] - 1}], got {fixed_site}")
        return np.full(g.shape[0], fixed_site, dtype=np.int64)
    if policy != "strongest":
        raise InputError(f"unknown serving policy {policy!r}; expected 'fixed' or 'strongest'")
    out = np.empty(g.shape[0], dtype=np.int64)
    cur = int(np.argmax(g[0])) if g.shape[0] else 0
    for t in range(g.shape[0]):
        best = int(np.argmax(g[t]))
        if g[t, best] > g[t, cur] + hysteresis_db:
            cur = best
        out[t] = cur
    return out


def target_power(csi: np.ndarray, serving: np.ndarray, config: PowerConfig = PowerConfig()) -> np.ndarray:
    """``p_t`` [W] per step: CSI ``(T, S, M, K)`` and serving site ``(T,)`` -> ``(T,)`` float64."""
    c = np.asarray(csi)
    s = np.asarray(serving, dtype=np.int64)
    if c.ndim != 4 or s.shape != (c.shape[0],):
        raise InputError(f"csi (T, S, M, K) and serving (T,) expected, got {c.shape} and {s.shape}")
    return required_power(c[np.arange(c.shape[0]), s], config)
