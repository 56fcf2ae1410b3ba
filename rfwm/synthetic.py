"""A small geometric multipath CSI generator for examples, demos and tests.

This is *not* the ray-traced channel (that is Sionna RT in ``sim_bridge``); it is a
closed-form model good enough to give representations something physical to show: a
receiver drives a circle at constant speed, each of ``n_sites`` AP sites has a 4x2
half-wavelength planar array, and each path (line of sight plus single-bounce point
scatterers) contributes ``a/d * exp(-j 2 pi f d / c)`` with the array response of its
arrival direction, over ``n_subcarriers`` tones spanning ``bandwidth``.
"""

from __future__ import annotations

import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S

C_LIGHT = 299_792_458.0


def example_csi(
    n_steps: int = 600,
    dt: float = CONTROL_STEP_S,
    speed: float = 0.4,
    radius: float = 4.0,
    carrier_hz: float = 2.14e9,
    bandwidth_hz: float = 20e6,
    n_subcarriers: int = 16,
    n_sites: int = 3,
    array_shape=(4, 2),
    n_scatterers: int = 12,
    seed: int = 0,
):
    """CSI time series ``(T, n_sites, 4*2, n_subcarriers)`` complex64 and the receiver track.

    Returns ``(csi, positions)`` with positions (T, 3) in metres.
    """
    rng = np.random.default_rng(seed)
    lam = C_LIGHT / carrier_hz
    t = np.arange(n_steps) * dt
    ang = speed * t / radius
    rx = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.full_like(ang, 0.12)], axis=1)
    site_ang = 2 * np.pi * np.arange(n_sites) / n_sites + 0.3
    sites = np.stack([9.0 * np.cos(site_ang), 9.0 * np.sin(site_ang), np.full(n_sites, 6.8)], axis=1)
    scat = np.concatenate([rng.uniform(-8, 8, (n_scatterers, 2)), rng.uniform(0, 3, (n_scatterers, 1))], axis=1)
    scat_gain = rng.uniform(0.2, 0.6, n_scatterers) * np.exp(2j * np.pi * rng.uniform(size=n_scatterers))
    ny, nz = array_shape
    iy, iz = np.meshgrid(np.arange(ny), np.arange(nz), indexing="ij")
    elem = np.stack([np.zeros(ny * nz), iy.ravel() * lam / 2, iz.ravel() * lam / 2], axis=1)  # (8, 3)
    freqs = carrier_hz + (np.arange(n_subcarriers) - (n_subcarriers - 1) / 2) * bandwidth_hz / n_subcarriers
    csi = np.zeros((n_steps, n_sites, ny * nz, n_subcarriers), dtype=np.complex128)
    for s in range(n_sites):
        ap = sites[s]
        # path list: (departure point seen from the AP, total length, complex gain)
        legs = [(rx, np.linalg.norm(rx - ap, axis=1), np.ones(n_steps, complex))]
        for k in range(n_scatterers):
            d1 = np.linalg.norm(scat[k] - ap)
            d2 = np.linalg.norm(rx - scat[k], axis=1)
            legs.append((np.broadcast_to(scat[k], rx.shape), d1 + d2, np.full(n_steps, scat_gain[k])))
        for point, length, gain in legs:
            u = (point - ap) / np.linalg.norm(point - ap, axis=1, keepdims=True)  # (T, 3) arrival dir
            steer = np.exp(2j * np.pi * (u @ elem.T) / lam)  # (T, 8)
            amp = gain * lam / (4 * np.pi * length)
            phase = np.exp(-2j * np.pi * freqs[None, :] * length[:, None] / C_LIGHT)  # (T, F)
            csi[:, s] += amp[:, None, None] * steer[:, :, None] * phase[:, None, :]
    return csi.astype(np.complex64), rx
