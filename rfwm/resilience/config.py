"""Settings of the adaptive resilience mechanism (E7/E8), free of torch so that specs and
the CLI can read their defaults without loading the models.

* :class:`DetectorConfig`: the latent-inconsistency detector (window K, weights alpha,
  CUSUM reference and slack, threshold delta, lens check).
* :class:`ResilienceConfig`: what happens on a detection (HSV re-alignment, VAE repair with
  data ratio r and epochs E).

Example::

    from rfwm.resilience.config import DetectorConfig
    DetectorConfig(window=5).weights()      # (5,) uniform alpha = 0.2
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError

LATENTS = ("mode", "probs")
STATISTICS = ("cusum", "delta")
MODES = ("auto", "hsv", "vae")


def default_alpha(k: int) -> np.ndarray:
    """Uniform weights 1/K: Delta is then the mean distance over the window."""
    return np.full(k, 1.0 / k)


@dataclass(frozen=True)
class DetectorConfig:
    """K steps, weights alpha (None = uniform), ``latent`` (mode | probs), ``statistic``
    (cusum | delta), the CUSUM reference ``mu0`` and slack ``kappa``, the threshold
    ``threshold`` (delta), the fewest delivered observations in a window for Delta_t to be
    defined, ``warmup`` steps after a reset that are not judged (the RSSM settles) and the
    ``history`` of states kept for locating the change point. ``lens_core`` (a packed core
    map, :mod:`.lens`) and ``lens_threshold`` configure the robot-side lens check (off
    without a core map)."""

    window: int = 5
    threshold: float = 5.0
    alpha: tuple[float, ...] | None = None
    latent: str = "mode"
    statistic: str = "cusum"
    mu0: float = 0.0
    kappa: float = 0.0
    min_observed: int = 2
    warmup: int = 40
    history: int = 64
    lens_core: str | None = None
    lens_threshold: float = float("inf")

    def weights(self) -> np.ndarray:
        if self.latent not in LATENTS or self.statistic not in STATISTICS:
            raise ValueError(
                f"latent must be one of {LATENTS} and statistic one of {STATISTICS}, "
                f"got {self.latent!r}, {self.statistic!r}"
            )
        a = default_alpha(self.window) if self.alpha is None else np.asarray(self.alpha, np.float64)
        if self.window < 1 or a.shape != (self.window,) or (a < 0).any() or a.sum() <= 0:
            raise ValueError(f"alpha must be {self.window} non-negative weights, got {self.alpha}")
        return a

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ResilienceConfig:
    """``adapt`` off = detect and log only. ``mode``: auto (HSV first, VAE if HSV does not
    restore consistency), hsv, vae. ``ratio`` r and ``epochs`` E of the VAE adaptation;
    ``max_adaptations`` per run."""

    adapt: bool = True
    mode: str = "auto"
    ratio: float = 0.5  # r = 0.5, E = 5: the E8 cell that completed 3/3 seeds (benchmarks/resilience)
    epochs: int = 5
    max_adaptations: int = 3
    seconds_per_sample_epoch: float | None = None
    step_s: float = CONTROL_STEP_S
    seed: int = 0

    def validate(self) -> "ResilienceConfig":
        if self.mode not in MODES:
            raise InputError(f"resilience mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not 0 < self.ratio <= 1:
            raise InputError(f"--ratio must be in (0, 1], got {self.ratio}")
        if self.epochs < 1 or self.max_adaptations < 0 or (self.seconds_per_sample_epoch or 0) < 0:
            raise InputError(
                f"--epochs must be >= 1 and max_adaptations >= 0, got {self.epochs}, {self.max_adaptations}"
            )
        return self

    def to_dict(self) -> dict:
        return asdict(self)
