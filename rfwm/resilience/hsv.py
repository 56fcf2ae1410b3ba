"""HSV colour transformations T_theta_i of the camera image (the set Theta of eq.
transformation_selection) applied before the observation transform.

theta = (hue shift [deg], saturation scale, value scale): ``h' = h + shift (mod 360)``,
``s' = min(1, s * sat_scale)``, ``v' = min(1, v * val_scale)``. The default set is the
product of a few saturation and value scales (hue shifts are supported, but our T_theta
ignores hue, so the default set has none).
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import numpy as np

from rfwm.infra.errors import InputError


@dataclass(frozen=True)
class HSVTransform:
    hue_shift_deg: float = 0.0
    sat_scale: float = 1.0
    val_scale: float = 1.0

    def __post_init__(self):
        if not (self.sat_scale >= 0 and self.val_scale >= 0):
            raise InputError(f"HSV scales must be >= 0, got {self.sat_scale}, {self.val_scale}")

    @property
    def is_identity(self) -> bool:
        return self.hue_shift_deg % 360 == 0 and self.sat_scale == 1 and self.val_scale == 1

    def to_dict(self) -> dict:
        return asdict(self)

    def __str__(self) -> str:
        return f"(h{self.hue_shift_deg:+g}, s*{self.sat_scale:g}, v*{self.val_scale:g})"


IDENTITY = HSVTransform()


def default_theta_set(
    sat_scales=(1.0, 0.7, 0.5, 0.35), val_scales=(0.7, 1.0, 1.4, 2.0, 2.8)
) -> tuple[HSVTransform, ...]:
    """Theta: identity first (ties resolve to 'change nothing'), then the product grid."""
    grid = [HSVTransform(0.0, s, v) for s, v in itertools.product(sat_scales, val_scales)]
    return (IDENTITY,) + tuple(t for t in grid if not t.is_identity)


def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """uint8 RGB ``(..., 3)`` -> float32 HSV ``(..., 3)``: h in [0, 360), s, v in [0, 1]."""
    x = np.asarray(rgb, dtype=np.float32) * np.float32(1 / 255)
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    v = np.maximum(np.maximum(r, g), b)
    c = v - np.minimum(np.minimum(r, g), b)
    s = np.where(v > 0, c / np.maximum(v, 1e-12), 0.0)
    safe = np.maximum(c, 1e-12)
    h = np.where(v == r, (g - b) / safe % 6, np.where(v == g, (b - r) / safe + 2, (r - g) / safe + 4))
    h = np.where(c > 0, h * 60.0, 0.0)
    return np.stack([h, s, v], axis=-1).astype(np.float32)


def hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    """float HSV ``(..., 3)`` (as :func:`rgb_to_hsv`) -> uint8 RGB ``(..., 3)``, rounded."""
    h, s, v = hsv[..., 0] / 60.0, hsv[..., 1], hsv[..., 2]
    c = v * s
    x = c * (1 - np.abs(h % 2 - 1))
    m = v - c
    sector = np.floor(h).astype(np.int64) % 6
    zero = np.zeros_like(c)
    r = np.choose(sector, [c, x, zero, zero, x, c])
    g = np.choose(sector, [x, c, c, x, zero, zero])
    b = np.choose(sector, [zero, zero, x, c, c, x])
    rgb = np.stack([r + m, g + m, b + m], axis=-1)
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def apply_hsv(rgb: np.ndarray, theta: HSVTransform) -> np.ndarray:
    """T_theta_i: uint8 RGB ``(..., H, W, 3)`` -> uint8 RGB of the same shape."""
    img = np.asarray(rgb)
    if img.dtype != np.uint8 or img.ndim < 3 or img.shape[-1] != 3:
        raise InputError(f"expected uint8 RGB images (..., H, W, 3), got {img.dtype} {img.shape}")
    if theta.is_identity:
        return img
    hsv = rgb_to_hsv(img)
    hsv[..., 0] = (hsv[..., 0] + theta.hue_shift_deg) % 360.0
    hsv[..., 1] = np.minimum(1.0, hsv[..., 1] * theta.sat_scale)
    hsv[..., 2] = np.minimum(1.0, hsv[..., 2] * theta.val_scale)
    return hsv_to_rgb(hsv)
