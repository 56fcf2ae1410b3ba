"""Floors of the memory a run's sizes need, checked in the specs before any work.

Each floor counts only what a run must hold at once for the sizes it was given (an episode
record of ``--max-steps`` steps, a training batch of ``--batch`` observations as float32, ...),
never the models or the libraries, so a refusal is certain to be right: a size refused here
could not have run. The error names the option and both figures
(:func:`rfwm.infra.io.check_memory`).

Example::

    check_episode_memory(10**9, "--max-steps")
    # InputError: --max-steps: expected sizes whose episode record fits in the 20.1 GiB available, got 2.57e+04 GiB
"""

from __future__ import annotations

from rfwm.infra.io import check_memory

OBS_PIXELS = 64 * 64
"""Pixels of one observation (and of one camera frame): 64 x 64."""

STEP_RECORD_BYTES = 2 * OBS_PIXELS * 3 + 3 * 8 * 16 * 8
"""Bytes one recorded episode step holds at least: the observation and the camera frame (uint8
RGB) and the CSI of three sites (8 antennas x 16 subcarriers, complex64)."""

TRACE_ROW_BYTES = 16 * 8
"""Bytes one closed-loop trace row holds at least: 16 float64 columns (time, pose, rho,
powers, reward, action, energy, latencies)."""


def check_episode_memory(max_steps: int, option: str = "--max-steps") -> None:
    """Refuse a step limit whose episode record (:data:`STEP_RECORD_BYTES` a step) cannot fit."""
    check_memory(float(max_steps) * STEP_RECORD_BYTES, "episode record", option)


def check_trace_memory(max_steps: int, option: str = "--max-steps") -> None:
    """Refuse a step limit whose closed-loop trace (:data:`TRACE_ROW_BYTES` a step) cannot fit."""
    check_memory(float(max_steps) * TRACE_ROW_BYTES, "trace", option)


def check_batch_memory(observations: float, option: str) -> None:
    """Refuse a batch of ``observations`` images whose float32 tensor alone cannot fit."""
    check_memory(float(observations) * OBS_PIXELS * 3 * 4, "training batch", option)


def check_mask_memory(frames: int, option: str = "--frames") -> None:
    """Refuse ``frames`` road masks (one byte a pixel) that cannot fit."""
    check_memory(float(frames) * OBS_PIXELS, "road masks", option)
