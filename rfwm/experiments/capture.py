"""Reading a user's CSI file: the ``--format``/``--key``/``--resample`` fields every command
that reads one shares, and ``rfwm csi-info``'s report of what a file holds.

Example::

    info = csi_info(CsiInfoSpec(format="auto"), Path("walk.dat"))
    info["shape"], info["sampling"]        # [540, 6, 30], '540 samples at 9.92 Hz median, non-uniform: ...'
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.capture import FORMAT_CHOICES, CsiCapture, load_csi
from rfwm.experiments.spec import Spec, param


@dataclass(frozen=True)
class CsiInputSpec(Spec):
    """How a CSI file is read: its format, the variable holding the CSI, and whether
    non-uniform samples are resampled onto a uniform grid."""

    format: str = param(
        "auto",
        "Input format; auto: from the extension and magic bytes (see docs/capture.md).",
        choices=FORMAT_CHOICES,
    )
    key: str | None = param(None, "Variable / dataset / member holding the CSI in a .npz, .mat or HDF5 file.")
    resample: bool = param(False, "Interpolate non-uniformly sampled CSI onto a uniform grid at the median rate.")

    def read(self, path: Path) -> CsiCapture:
        """The capture in ``path`` as this spec reads it (:func:`rfwm.capture.load_csi`)."""
        self.validate()
        return load_csi(path, format=self.format, key=self.key, resample=self.resample)


@dataclass(frozen=True)
class CsiInfoSpec(CsiInputSpec):
    """What ``rfwm csi-info`` reads: the input fields alone."""


def csi_info(spec: CsiInfoSpec, path: Path) -> dict:
    """What ``path`` holds: ``format``, ``shape``, ``dtype``, ``axes``, ``antennas``,
    ``subcarriers`` (lowest, highest index, count), ``sample_rate_hz``, ``uniform``, ``sampling``
    (one line), ``duration_s`` and the device ``info``."""
    cap = spec.read(path)
    s = cap.sampling()
    t = cap.timestamps_s
    sub = cap.subcarriers
    return {
        "file": str(path),
        "format": cap.format,
        "shape": list(cap.csi.shape),
        "dtype": str(cap.csi.dtype),
        "axes": list(cap.axes),
        "antennas": list(cap.antennas),
        "subcarriers": None if sub is None else [int(sub.min()), int(sub.max()), int(len(sub))],
        "sample_rate_hz": s.rate_hz,
        "uniform": s.uniform,
        "sampling": s.describe(),
        "duration_s": None if t is None or len(t) < 2 else float(t[-1] - t[0]),
        "info": {k: (v.item() if isinstance(v, np.generic) else v) for k, v in cap.info.items()},
    }


def describe_info(info: dict) -> list[str]:
    """The lines ``rfwm csi-info`` prints for :func:`csi_info`'s result."""
    rows = [("shape", f"{tuple(info['shape'])} {info['dtype']} ({', '.join(info['axes'])})")]
    rows.append(("sampling", info["sampling"]))
    if info["duration_s"] is not None:
        rows.append(("duration", f"{info['duration_s']:.6g} s"))
    if info["antennas"]:
        shown = info["antennas"] if len(info["antennas"]) <= 8 else info["antennas"][:8] + ["..."]
        rows.append(("antennas", f"{len(info['antennas'])}: {' '.join(shown)}"))
    if info["subcarriers"] is not None:
        low, high, n = info["subcarriers"]
        rows.append(("subcarriers", f"{n}, indices {low} .. {high}"))
    rows += list(info["info"].items())
    width = max(len(k) for k, _ in rows)
    return [f"{info['file']}: {info['format']}"] + [f"  {k:<{width}}  {v}" for k, v in rows]
