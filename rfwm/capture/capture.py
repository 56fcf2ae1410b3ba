"""A CSI capture as rfwm reads it: the array, its time stamps and its layout.

Every reader returns a :class:`CsiCapture`. Capture tools' files give complex64 CSI of
shape (T, M, K): T packets (time), M antenna links (receive x transmit chains, flattened
receive-major) and K subcarriers. Array files (.npy, .npz, .mat, .h5) give the array as
stored, (T, ...), so the representations see the same (T, 3, 8, 16) site x antenna x
subcarrier series that ``rfwm example-csi`` and ``rfwm channel`` write.

Example::

    cap = load_csi(Path("walk.dat"))            # Intel 5300 log
    cap.csi.shape                               # (540, 6, 30)
    cap.sampling().describe()                   # '540 samples, 9.8 Hz median, non-uniform: ...'
    cap.resampled().csi.shape                   # on a uniform grid at the median rate
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rfwm.infra.errors import InputError

UNIFORM_TOLERANCE = 0.1  # sampling is uniform when every interval is within 10 % of the median
GAP_FACTOR = 1.5  # an interval over 1.5 median intervals counts as a gap (packets lost)


@dataclass(frozen=True)
class Sampling:
    """How the samples of a capture are spaced in time. Intervals in seconds."""

    n: int
    rate_hz: float | None  # 1 / median interval (or the rate the file declares, without time stamps)
    median_dt_s: float | None
    min_dt_s: float | None
    max_dt_s: float | None
    uniform: bool
    gaps: int  # intervals over GAP_FACTOR median intervals
    from_timestamps: bool

    def describe(self) -> str:
        """One line, e.g. ``'500 samples at 100 Hz, uniform'``."""
        if self.rate_hz is None:
            what = "one time stamp" if self.from_timestamps else "no time stamps or rate in the file"
            return f"{self.n} sample(s), {what}"
        head = f"{self.n} samples at {self.rate_hz:.6g} Hz"
        if not self.from_timestamps:
            return f"{head} (declared by the file, no time stamps)"
        if self.uniform:
            return f"{head} median, uniform"
        return (
            f"{head} median, non-uniform: intervals {1e3 * self.min_dt_s:.4g}-{1e3 * self.max_dt_s:.4g} ms, "
            f"{self.gaps} gap(s) over {GAP_FACTOR:g}x the median"
        )


@dataclass(frozen=True)
class CsiCapture:
    """CSI read from one file.

    ``csi``: (T, M, K) complex64 for capture tools' files, (T, ...) as stored for array
    files. ``timestamps_s``: (T,) float64 seconds on the capture's clock, or None.
    ``declared_rate_hz``: a rate the file states (``dt``/``fs``), or None. ``axes`` names
    the axes of ``csi``; ``antennas`` labels the M axis (``rx0-tx1``); ``subcarriers``:
    (K,) subcarrier indices where the format records them; ``info``: device facts
    (bandwidth, chip, packets skipped)."""

    csi: np.ndarray
    source: Path
    format: str
    timestamps_s: np.ndarray | None = None
    declared_rate_hz: float | None = None
    axes: tuple[str, ...] = ("time",)
    antennas: tuple[str, ...] = ()
    subcarriers: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def sample_rate_hz(self) -> float | None:
        return self.sampling().rate_hz

    def sampling(self) -> Sampling:
        """The spacing of the samples (:class:`Sampling`)."""
        n = int(self.csi.shape[0])
        t = self.timestamps_s
        if t is not None and n < 2:
            return Sampling(n, None, None, None, None, True, 0, True)
        if t is None:
            rate = self.declared_rate_hz
            dt = 1.0 / rate if rate else None
            return Sampling(n, rate, dt, dt, dt, True, 0, False)
        dt = np.diff(t)
        med = float(np.median(dt))
        if not med > 0:
            raise InputError(f"{self.source}: time stamps do not increase (median interval {med:g} s)")
        uniform = bool(np.all(np.abs(dt - med) <= UNIFORM_TOLERANCE * med))
        gaps = int(np.count_nonzero(dt > GAP_FACTOR * med))
        return Sampling(n, 1.0 / med, med, float(dt.min()), float(dt.max()), uniform, gaps, True)

    def resampled(self, rate_hz: float | None = None) -> "CsiCapture":
        """This capture linearly interpolated (real and imaginary parts) onto a uniform grid
        at ``rate_hz`` (default: the median rate) from the first to the last time stamp.
        A capture without time stamps is returned unchanged."""
        t = self.timestamps_s
        if t is None or len(t) < 2:
            return self
        t, x = _increasing(t, self.csi, self.source)
        rate = rate_hz or 1.0 / float(np.median(np.diff(t)))
        n_out = int(np.floor((t[-1] - t[0]) * rate + 1e-9)) + 1
        grid = t[0] + np.arange(n_out) / rate
        out = interpolate(t, x, grid)
        info = dict(self.info, resampled_from=int(len(self.timestamps_s)), resampled_rate_hz=rate)
        return dataclasses.replace(self, csi=out, timestamps_s=grid, info=info)


def _increasing(t: np.ndarray, x: np.ndarray, source: Path) -> tuple[np.ndarray, np.ndarray]:
    """Time stamps and samples with repeated stamps dropped; refuses stamps that go back."""
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0)
    if back.size:
        i = int(back[0]) + 1
        raise InputError(f"{source}: time stamp of sample {i} ({t[i]:.6f} s) is before the previous one")
    keep = np.r_[True, dt > 0]
    return t[keep], x[keep]


def interpolate(t: np.ndarray, x: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """``x`` (T, ...) sampled at increasing ``t`` (T,), linearly interpolated at ``grid``
    (N,) inside [t[0], t[-1]]; keeps the dtype of ``x``.

    Example::

        interpolate(np.array([0.0, 1.0]), np.array([0.0, 2.0]), np.array([0.25]))   # [0.5]
    """
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 2)
    w = ((grid - t[i]) / (t[i + 1] - t[i])).reshape((-1,) + (1,) * (x.ndim - 1))
    out = x[i] * (1.0 - w) + x[i + 1] * w
    return out.astype(x.dtype, copy=False)


def link_labels(n_rx: int, n_tx: int, rx: str = "rx", tx: str = "tx") -> tuple[str, ...]:
    """Labels of the M axis of (T, n_rx * n_tx, K) CSI, receive-major: ``rx0-tx0, rx0-tx1, ...``."""
    return tuple(f"{rx}{r}-{tx}{k}" for r in range(n_rx) for k in range(n_tx))


def unwrap_counter(ticks: np.ndarray, bits: int) -> np.ndarray:
    """A free-running ``bits``-bit counter (T,) unwrapped into int64 ticks from the first."""
    ticks = ticks.astype(np.int64)
    if ticks.size == 0:
        return ticks
    steps = np.diff(ticks) % (1 << bits)
    return ticks[0] + np.r_[0, np.cumsum(steps)]


def most_common(layouts: list) -> tuple[np.ndarray, object]:
    """(mask of the records with the most frequent layout, that layout); ties go to the first seen."""
    counts: dict = {}
    for layout in layouts:
        counts[layout] = counts.get(layout, 0) + 1
    best = max(counts, key=counts.get)
    return np.array([layout == best for layout in layouts]), best
