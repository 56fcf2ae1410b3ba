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

import numba as nb
import numpy as np

from rfwm.infra.errors import InputError
from rfwm.link.handover import HandoverConfig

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
    if c.ndim >= 2 and c.dtype in (np.complex64, np.complex128) and c.size:
        flat = np.ascontiguousarray(c.reshape((-1,) + c.shape[-2:]))
        out = np.empty((flat.shape[0], c.shape[-1]))
        _mrc_gains_kernel(flat, out)
        return out.reshape(c.shape[:-2] + (c.shape[-1],))
    return np.sum(np.abs(c.astype(np.complex128)) ** 2, axis=-2)


@nb.njit(cache=True, nogil=True)
def _mrc_gains_kernel(csi, out):
    """out[n, k] = sum_m (re^2 + im^2) of csi[n, m, k] in float64 (within an ulp or two of
    NumPy's ``abs(z)**2``): the per-step path of the closed loop."""
    for n in range(csi.shape[0]):
        for k in range(csi.shape[2]):
            acc = 0.0
            for m in range(csi.shape[1]):
                re = np.float64(csi[n, m, k].real)
                im = np.float64(csi[n, m, k].imag)
                acc += re * re + im * im
            out[n, k] = acc


def required_power(
    csi: np.ndarray, config: PowerConfig = PowerConfig(), clip: bool = True, iterations: int = 100
) -> np.ndarray:
    """Power [W] the robot needs towards one AP: CSI ``(..., M, K)`` -> ``(...)`` float64.

    A channel with no energy at all needs infinite power (``p_max`` after clipping).
    """
    c = np.asarray(csi)
    if c.ndim < 2 or c.shape[-1] < 1 or c.shape[-2] < 1:
        raise InputError(f"csi: expected shape (..., antennas, subcarriers), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise InputError("csi: contains NaN/Inf")
    return required_power_from_gains(mrc_gains(c), config, clip, iterations)


def required_power_from_gains(
    gains: np.ndarray, config: PowerConfig = PowerConfig(), clip: bool = True, iterations: int = 100
) -> np.ndarray:
    """:func:`required_power` from MRC gains ``(..., K)`` (:func:`mrc_gains`) already computed
    (the closed loop's per-step path: one gains pass serves the serving choice, p_t and
    the link's rates)."""
    g = np.asarray(gains, dtype=np.float64)
    if g.ndim < 1 or g.shape[-1] < 1 or not np.all(np.isfinite(g)):
        raise InputError(f"MRC gains: expected finite (..., subcarriers), got shape {g.shape}")
    n_sub = g.shape[-1]
    beta = g / (config.noise_power_w * 10 ** (config.link_margin_db / 10))  # SNR per watt
    need = config.target_rate_bps * n_sub / config.bandwidth_hz  # sum_k log2(1+p b_k)
    lead = beta.shape[:-1]
    flat = np.ascontiguousarray(beta.reshape(-1, n_sub))
    p = _solve_power(flat, float(need), int(iterations)).reshape(lead)
    if clip:  # == np.clip (p is never NaN), without its wrapper's cost
        p = np.minimum(np.maximum(p, config.p_min_w), config.p_max_w)
    return p


@nb.njit(cache=True, nogil=True)
def _solve_power(beta, need, iterations):
    """Smallest p with sum_k log2(1 + p beta[n, k]) >= need, per row n (inf if beta == 0).

    Bisection on log p inside a bracket: with every subcarrier as good as the best one the
    rate is at most K log2(1 + p b_max); with only the best one it is at least log2(1 + p b_max).
    """
    n, k = beta.shape
    out = np.empty(n)
    ln2 = np.log(2.0)
    for i in range(n):
        bmax = 0.0
        for j in range(k):
            bmax = max(bmax, beta[i, j])
        if bmax <= 0.0:
            out[i] = np.inf
            continue
        lo = np.log(np.expm1(need / k * ln2)) - np.log(bmax) - 1e-9
        hi = need * ln2 - np.log(bmax) + 1.0
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            if mid == lo or mid == hi:  # lo, hi adjacent floats: no later step changes hi
                break
            pm = np.exp(mid)
            rate = 0.0
            for j in range(k):
                rate += np.log1p(pm * beta[i, j])
            if rate / ln2 >= need:
                hi = mid
            else:
                lo = mid
        out[i] = np.exp(hi)
    return out


def uplink_rate(
    csi: np.ndarray, power_w: np.ndarray | float, config: PowerConfig = PowerConfig(), gains: np.ndarray | None = None
) -> np.ndarray:
    """Achievable rate [bit/s] at power ``power_w``: CSI ``(..., M, K)`` -> ``(...)``.
    ``gains``: its :func:`mrc_gains` ``(..., K)``, when already computed (``csi`` is then
    not read)."""
    g = mrc_gains(np.asarray(csi)) if gains is None else gains
    beta = g / (config.noise_power_w * 10 ** (config.link_margin_db / 10))
    p = np.asarray(power_w, dtype=np.float64)
    n_sub = beta.shape[-1]
    if beta.ndim == 1 and p.ndim == 0:  # one link: the per-step case
        return np.float64(config.bandwidth_hz / n_sub * _log2_rate_sum(beta, float(p)))
    return config.bandwidth_hz / n_sub * np.sum(np.log2(1.0 + p[..., None] * beta), axis=-1)


@nb.njit(cache=True, nogil=True)
def _log2_rate_sum(beta, p):
    """sum_k log2(1 + p beta_k) for one link (beta (K,))."""
    acc = 0.0
    for k in range(beta.shape[0]):
        acc += np.log2(1.0 + p * beta[k])
    return acc


def site_gains_db(csi: np.ndarray) -> np.ndarray:
    """Mean MRC gain per AP site in dB: ``(..., S, M, K)`` -> ``(..., S)``."""
    return site_gains_db_from_gains(mrc_gains(csi))


def site_gains_db_from_gains(gains: np.ndarray) -> np.ndarray:
    """:func:`site_gains_db` from the MRC gains ``(..., S, K)`` already computed."""
    g = gains.mean(axis=-1)
    if np.all(g > 0):  # the usual case, without errstate's cost
        return 10 * np.log10(g)
    with np.errstate(divide="ignore"):
        return 10 * np.log10(g)


class ServingSelector:
    """Step-by-step serving-AP choice (the state a live link keeps between steps).

    ``fixed``: always ``fixed_site`` (training conditions). ``strongest``: start on the
    strongest site and hand over on the A3 event: another site is ``hysteresis_db`` stronger
    than the serving one for ``ttt_steps`` consecutive steps (the time-to-trigger; defaults in
    :class:`rfwm.link.handover.HandoverConfig`).
    """

    def __init__(
        self,
        n_sites: int,
        policy: str = "fixed",
        fixed_site: int = 0,
        hysteresis_db: float = HandoverConfig.hysteresis_db,
        ttt_steps: int = HandoverConfig().ttt_steps,
    ):
        if policy not in ("fixed", "strongest"):
            raise InputError(f"unknown serving policy {policy!r}; expected 'fixed' or 'strongest'")
        if policy == "fixed" and not 0 <= fixed_site < n_sites:
            raise InputError(f"fixed_site must be in [0, {n_sites - 1}], got {fixed_site}")
        self.policy, self.fixed_site, self.hysteresis_db = policy, fixed_site, hysteresis_db
        self.ttt_steps = max(1, int(ttt_steps))
        self.current: int | None = None
        self._candidate: int | None = None
        self._held = 0

    def reset(self) -> None:
        self.current, self._candidate, self._held = None, None, 0

    def update(self, gains_db: np.ndarray) -> int:
        """Serving site for this step from the site gains ``(S,)`` [dB]."""
        if self.policy == "fixed":
            self.current = self.fixed_site
            return self.current
        best = int(np.argmax(gains_db))
        if self.current is None:
            self.current = best
        elif best != self.current and gains_db[best] > gains_db[self.current] + self.hysteresis_db:
            self._held = self._held + 1 if best == self._candidate else 1
            self._candidate = best
            if self._held >= self.ttt_steps:
                self.current, self._candidate, self._held = best, None, 0
        else:
            self._candidate, self._held = None, 0
        return self.current


def select_serving(
    gains_db: np.ndarray,
    policy: str = "fixed",
    fixed_site: int = 0,
    hysteresis_db: float = HandoverConfig.hysteresis_db,
    ttt_steps: int = HandoverConfig().ttt_steps,
) -> np.ndarray:
    """Serving AP index per step from site gains ``(T, S)`` [dB] -> ``(T,)`` int (see
    :class:`ServingSelector`)."""
    g = np.asarray(gains_db, dtype=np.float64)
    if g.ndim != 2:
        raise InputError(f"gains_db: expected (T, S), got {g.shape}")
    selector = ServingSelector(g.shape[1], policy, fixed_site, hysteresis_db, ttt_steps)
    return np.array([selector.update(row) for row in g], dtype=np.int64)


def target_power(csi: np.ndarray, serving: np.ndarray, config: PowerConfig = PowerConfig()) -> np.ndarray:
    """``p_t`` [W] per step: CSI ``(T, S, M, K)`` and serving site ``(T,)`` -> ``(T,)`` float64."""
    c = np.asarray(csi)
    s = np.asarray(serving, dtype=np.int64)
    if c.ndim != 4 or s.shape != (c.shape[0],):
        raise InputError(f"csi (T, S, M, K) and serving (T,) expected, got {c.shape} and {s.shape}")
    return required_power(c[np.arange(c.shape[0]), s], config)
