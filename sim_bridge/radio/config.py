"""Radio and ray-tracing settings (Table "Software & Wireless Configurations" of the paper)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

SPEED_OF_LIGHT = 299_792_458.0


@dataclass(frozen=True)
class RadioConfig:
    """Carrier/bandwidth in Hz. Each AP site carries a planar array of ``ap_rows`` x
    ``ap_cols`` vertically polarised elements spaced ``ap_spacing_m`` apart (half a
    wavelength at the *design* carrier, so the hardware stays the same when E4 shifts the
    carrier). The robot has one isotropic vertically polarised antenna."""

    carrier_hz: float = 2.14e9
    bandwidth_hz: float = 20e6
    n_subcarriers: int = 16
    ap_rows: int = 2
    ap_cols: int = 4
    ap_spacing_m: float = 0.5 * SPEED_OF_LIGHT / 2.14e9
    ap_pattern: str = "tr38901"

    @property
    def n_ap_antennas(self) -> int:
        return self.ap_rows * self.ap_cols

    @property
    def wavelength_m(self) -> float:
        return SPEED_OF_LIGHT / self.carrier_hz

    def subcarrier_offsets_hz(self) -> np.ndarray:
        """Baseband subcarrier frequencies ``(K,)`` [Hz], centred on the carrier, spacing B/K."""
        k = np.arange(self.n_subcarriers) - (self.n_subcarriers - 1) / 2
        return k * (self.bandwidth_hz / self.n_subcarriers)

    def with_carrier(self, carrier_hz: float) -> "RadioConfig":
        return dataclasses.replace(self, carrier_hz=float(carrier_hz))


@dataclass(frozen=True)
class SolverConfig:
    """Sionna RT PathSolver settings. Specular reflection and refraction are always traced
    with LoS; ``diffraction`` adds first-order edge diffraction."""

    max_depth: int = 3
    samples_per_src: int = 200_000
    max_num_paths_per_src: int = 1_000_000
    refraction: bool = True
    diffraction: bool = False
    seed: int = 42
