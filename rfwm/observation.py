"""The observation transform T_theta: robot camera RGB -> normalized Gym CarRacing-style image.

HSV thresholds extract the drivable road (low saturation, mid-to-high value: gray asphalt
and its white marking); road pixels become CarRacing's road gray, everything else its
grass green, and a red car marker is drawn at the bottom centre where CarRacing shows the
car. ``theta`` also carries a brightness gain and gamma applied before thresholding and an
optional majority filter: the parameter family the resilience mechanism adapts (E7
illumination, E8 mud patches).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from rfwm.infra.errors import InputError

CARRACING_ROAD = (105, 105, 105)
CARRACING_GRASS = (102, 204, 102)
CARRACING_CAR = (204, 0, 0)


@dataclass(frozen=True)
class TransformParams:
    """theta. Saturation/value in [0, 1]; ``gain`` and ``gamma`` act on value first
    (``v' = min(1, gain * v) ** gamma``); ``majority`` is the odd side of a square majority
    filter on the mask (0 = off); ``car`` draws the car marker."""

    road_s_max: float = 0.22
    road_v_min: float = 0.25
    road_v_max: float = 1.0
    gain: float = 1.0
    gamma: float = 1.0
    majority: int = 0
    car: bool = True


def rgb_to_sv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Saturation and value ``(..., H, W)`` in [0, 1] of uint8 RGB ``(..., H, W, 3)``."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    vmax = np.maximum(np.maximum(r, g), b)  # channel-wise on uint8: far cheaper than max(axis=-1)
    vmin = np.minimum(np.minimum(r, g), b)
    v = vmax.astype(np.float32)
    s = (v - vmin) / np.maximum(v, 1.0)  # 0 where v == 0 (then vmin == 0 too)
    return s, v * np.float32(1 / 255)


def _majority(mask: np.ndarray, k: int) -> np.ndarray:
    from scipy.ndimage import uniform_filter

    return uniform_filter(mask.astype(np.float32), size=(1,) * (mask.ndim - 2) + (k, k), mode="nearest") > 0.5


def road_mask(rgb: np.ndarray, theta: TransformParams = TransformParams()) -> np.ndarray:
    """Boolean road mask ``(..., H, W)`` of uint8 RGB images ``(..., H, W, 3)``."""
    img = np.asarray(rgb)
    if img.dtype != np.uint8 or img.ndim < 3 or img.shape[-1] != 3:
        raise InputError(f"expected uint8 RGB images (..., H, W, 3), got {img.dtype} {img.shape}")
    s, v = rgb_to_sv(img)
    v = np.minimum(1.0, theta.gain * v) ** theta.gamma
    mask = (s <= theta.road_s_max) & (v >= theta.road_v_min) & (v <= theta.road_v_max)
    if theta.majority and theta.majority > 1:
        mask = _majority(mask, theta.majority)
    return mask


def transform(rgb: np.ndarray, theta: TransformParams = TransformParams()) -> np.ndarray:
    """T_theta: uint8 RGB ``(..., H, W, 3)`` -> CarRacing-style uint8 ``(..., H, W, 3)``.

    One image with ``gamma == 1`` and no majority filter (the camera's per-step case) goes
    through one numba pass with the same float32 arithmetic as the NumPy path below (equal
    bit for bit, tested); everything else through NumPy."""
    img = np.asarray(rgb)
    if img.dtype == np.uint8 and img.ndim == 3 and img.shape[-1] == 3 and theta.gamma == 1.0 and theta.majority <= 1:
        h, w = img.shape[:2]
        out = np.empty((h, w, 3), dtype=np.uint8)
        r0, r1, c0, c1 = _car_box(h, w) if theta.car else (0, 0, 0, 0)
        r0, r1, _ = slice(r0, r1).indices(h)  # NumPy's slice bounds (tiny images)
        c0, c1, _ = slice(c0, c1).indices(w)
        _transform_kernel(
            np.ascontiguousarray(img),
            np.float32(theta.road_s_max),
            np.float32(theta.road_v_min),
            np.float32(theta.road_v_max),
            np.float32(theta.gain),
            r0,
            r1,
            c0,
            c1,
            out,
        )
        return out
    return render_mask(road_mask(rgb, theta), theta.car)


def _car_box(h: int, w: int) -> tuple[int, int, int, int]:
    """Rows r0:r1 and columns c0:c1 of the car marker in an ``h x w`` image."""
    ch, cw = max(h // 10, 2), max(w // 16, 2)
    r0, c0 = h - ch - max(h // 32, 1), w // 2 - cw // 2
    return r0, r0 + ch, c0, c0 + cw


@njit(cache=True, nogil=True)
def _transform_kernel(rgb, s_max, v_min, v_max, gain, r0, r1, c0, c1, out):
    """Fused rgb_to_sv -> thresholds -> render_mask for one (H, W, 3) uint8 image, in the
    NumPy path's float32 operations (thresholds and gain already float32, gamma == 1)."""
    one = np.float32(1.0)
    inv255 = np.float32(1 / 255)
    for i in range(rgb.shape[0]):
        for j in range(rgb.shape[1]):
            r = rgb[i, j, 0]
            g = rgb[i, j, 1]
            b = rgb[i, j, 2]
            hi = max(max(r, g), b)
            lo = min(min(r, g), b)
            v = np.float32(hi)
            s = (v - np.float32(lo)) / max(v, one)
            vv = min(one, gain * (v * inv255))
            color = CARRACING_ROAD if (s <= s_max and vv >= v_min and vv <= v_max) else CARRACING_GRASS
            out[i, j, 0] = color[0]
            out[i, j, 1] = color[1]
            out[i, j, 2] = color[2]
    for i in range(r0, r1):
        for j in range(c0, c1):
            out[i, j, 0] = CARRACING_CAR[0]
            out[i, j, 1] = CARRACING_CAR[1]
            out[i, j, 2] = CARRACING_CAR[2]


def render_mask(mask: np.ndarray, car: bool = True) -> np.ndarray:
    """The CarRacing-style image ``(..., H, W, 3)`` uint8 of a road mask ``(..., H, W)``:
    road gray, grass green and (``car``) the red car marker."""
    mask = np.asarray(mask, dtype=bool)
    out = np.empty(mask.shape + (3,), dtype=np.uint8)
    out[...] = CARRACING_GRASS
    out[mask] = CARRACING_ROAD
    if car:
        r0, r1, c0, c1 = _car_box(*mask.shape[-2:])
        out[..., r0:r1, c0:c1, :] = CARRACING_CAR
    return out


def observation_mask(obs: np.ndarray) -> np.ndarray:
    """The road mask ``(..., H, W)`` of CarRacing-style observations (road-gray pixels)."""
    return np.all(np.asarray(obs) == np.asarray(CARRACING_ROAD, np.uint8), axis=-1)


def normalize(obs: np.ndarray) -> np.ndarray:
    """uint8 ``(..., H, W, 3)`` -> float32 ``(..., 3, H, W)`` in [-0.5, 0.5] for the networks."""
    x = np.asarray(obs, dtype=np.float32) / 255.0 - 0.5
    return np.moveaxis(x, -1, -3)
