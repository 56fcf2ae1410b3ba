"""The capture formats rfwm reads, how each is recognised, and :func:`load_csi`.

``--format auto`` (:func:`detect_format`) tries the formats whose extension the file has,
by their magic bytes or first record, then every format; a file none recognises is
refused with the formats to name instead.

Example::

    detect_format(Path("walk.dat"))                     # 'intel' (or 'atheros', by the first record)
    cap = load_csi(Path("walk.dat"), resample=True)     # uniform grid at the median rate
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Callable

from rfwm.capture import arrays, atheros, esp32, intel, nexmon, picoscenes
from rfwm.capture.binary import read_bytes
from rfwm.capture.capture import CsiCapture
from rfwm.infra.errors import InputError

SNIFF_BYTES = 4096


@dataclass(frozen=True)
class CaptureFormat:
    """A readable format: ``read(path, key)`` and ``sniff(first bytes) -> bool``."""

    name: str
    description: str
    extensions: tuple[str, ...]
    read: Callable[[Path, str | None], CsiCapture]
    sniff: Callable[[bytes], bool]


_NEXMON_4358 = partial(nexmon.read_nexmon, name="nexmon-4358")
_NEXMON_4366 = partial(nexmon.read_nexmon, name="nexmon-4366c0")
_FORMATS = (
    # name, description, extensions, read, sniff
    ("npy", "NumPy array", (".npy",), arrays.read_numpy, lambda h: h[:6] == arrays.NPY_MAGIC),
    ("npz", "NumPy archive (member csi/series or --key)", (".npz",), arrays.read_numpy, arrays.is_zip),
    ("mat", "MATLAB v5 .mat (scipy)", (".mat",), arrays.read_mat, arrays.is_mat5),
    ("mat73", "MATLAB v7.3 .mat (HDF5, h5py)", (".mat",), arrays.read_mat, arrays.is_mat73),
    ("hdf5", "HDF5 dataset csi or --key (h5py)", (".h5", ".hdf5", ".hdf"), arrays.read_hdf5, arrays.is_hdf5),
    ("intel", "Intel 5300 CSI Tool log", (".dat",), intel.read_intel, intel.looks_like),
    ("atheros", "Atheros CSI Tool log", (".dat",), atheros.read_atheros, atheros.looks_like),
    ("nexmon", "nexmon_csi pcap, int16 CSI (bcm43455c0, bcm4339)", (".pcap",), nexmon.read_nexmon, nexmon.looks_like),
    ("nexmon-4358", "nexmon_csi pcap, bcm4358 packed floats", (".pcap",), _NEXMON_4358, lambda h: False),
    ("nexmon-4366c0", "nexmon_csi pcap, bcm4366c0 packed floats", (".pcap",), _NEXMON_4366, lambda h: False),
    ("esp32", "ESP32-CSI-Tool CSV", (".csv", ".txt", ".log"), esp32.read_esp32, esp32.looks_like),
    ("picoscenes", "PicoScenes .csi", (".csi",), picoscenes.read_picoscenes, picoscenes.looks_like),
)
FORMATS: dict[str, CaptureFormat] = {row[0]: CaptureFormat(*row) for row in _FORMATS}
FORMAT_CHOICES = ("auto",) + tuple(FORMATS)


def detect_format(path: Path) -> str:
    """The name of the format of ``path`` from its first bytes, formats of its extension
    first; a file no format recognises goes to its extension's reader, which says why."""
    head = read_bytes(path)[:SNIFF_BYTES]
    suffix = path.suffix.lower()
    by_extension = [f for f in FORMATS.values() if suffix in f.extensions]
    for fmt in by_extension + [f for f in FORMATS.values() if f not in by_extension]:
        if fmt.sniff(head):
            return fmt.name
    if by_extension:  # the extension's reader says what is wrong with the file
        return by_extension[0].name
    raise InputError(
        f"{path}: cannot tell the capture format from the extension {suffix or '(none)'} and first bytes "
        f"{head[:8].hex()}; name it with --format ({', '.join(FORMATS)})"
    )


def load_csi(path: str | Path, format: str = "auto", key: str | None = None, resample: bool = False) -> CsiCapture:
    """Read ``path`` as ``format`` (a name of :data:`FORMATS`, or ``auto``); ``key`` names
    the variable/dataset/member of an array file; ``resample`` interpolates onto a
    uniform grid at the median rate (:meth:`CsiCapture.resampled`)."""
    path = Path(path)
    if format not in FORMAT_CHOICES:
        raise InputError(f"--format must be one of {', '.join(FORMAT_CHOICES)}, got {format!r}")
    name = detect_format(path) if format == "auto" else format
    if key is not None and name not in ("npz", "mat", "mat73", "hdf5"):
        raise InputError(f"{path}: --key names a variable of .npz/.mat/HDF5 files, not of a {name} capture")
    capture = FORMATS[name].read(path, key)
    if capture.csi.shape[0] == 0:
        raise InputError(f"{path}: no samples")
    return capture.resampled() if resample else capture
