"""The robot-side lens check: a second detection trigger beside the latent inconsistency.

Delta_t only rises when an obstruction changes C-JEPA's latent path; on a straight a mud
patch over the road often does not (measured: in 2 of 3 E8 seeds Delta_t rose only at the
first bend, 230 steps after the mud). The robot, though, sees its own camera: the *core*
pixels, where the road lies in at least 90 % of the nominal frames (D_past), are almost
never non-road for K frames in a row on a nominal lap, while an opaque patch over the road
keeps a fixed set of them non-road.

``persistent_occlusion`` is the fraction of core pixels that are non-road in every one of
the last K masks (measured: at most 0.04-0.08 over nominal laps, 0.6 with E8's mud). The
robot flags the controller when it reaches the calibrated threshold; the controller then
runs the same mechanism as for a Delta_t detection.
"""

from __future__ import annotations

import numpy as np

from rfwm.infra.errors import InputError


def core_pixels(road_frequency: np.ndarray, level: float = 0.9) -> np.ndarray:
    """(H, W) bool: pixels that are road in at least ``level`` of the nominal masks."""
    if not 0 < level <= 1:
        raise InputError(f"core level must be in (0, 1], got {level}")
    return np.asarray(road_frequency) >= level


def persistent_occlusion(recent_masks: np.ndarray, core: np.ndarray) -> float:
    """Fraction of ``core`` pixels (H, W) that are non-road in all of ``recent_masks`` (K, H, W)."""
    m = np.asarray(recent_masks, dtype=bool)
    if m.ndim != 3 or m.shape[1:] != core.shape or len(m) == 0:
        raise InputError(f"expected (K, H, W) masks matching the core map {core.shape}, got {m.shape}")
    n = int(core.sum())
    if n == 0:
        return 0.0
    return float(((~m).all(axis=0) & core).sum() / n)


def pack_core(core: np.ndarray) -> str:
    """A core map as a hex string (for the detector's JSON calibration)."""
    c = np.asarray(core, dtype=bool)
    return f"{c.shape[0]}x{c.shape[1]}:" + np.packbits(c.reshape(-1)).tobytes().hex()


def unpack_core(text: str) -> np.ndarray:
    try:
        shape, data = text.split(":")
        h, w = (int(v) for v in shape.split("x"))
        bits = np.unpackbits(np.frombuffer(bytes.fromhex(data), dtype=np.uint8))[: h * w]
        if bits.size != h * w:
            raise ValueError("too few bits")
    except ValueError as exc:
        raise InputError(f"not a packed core map ({exc})") from None
    return bits.reshape(h, w).astype(bool)
