"""Array files: NumPy ``.npy``/``.npz``, MATLAB ``.mat`` (v5 through scipy, v7.3 through
h5py) and HDF5 ``.h5``/``.hdf5``.

The CSI is the variable (dataset) named by ``key``, else the first of ``csi``, ``series``,
``CSI``, ``H``, or the only numeric array (the largest one for HDF5). Time stamps come from a
sibling named ``timestamps_s``, ``timestamps``, ``timestamp`` or ``t`` (seconds, one per
sample); a declared rate from ``fs``/``sample_rate_hz`` (Hz) or ``dt`` (seconds). MATLAB
v7.3 stores arrays transposed and complex numbers as (real, imag) compounds: both are
undone, so a MATLAB ``size`` of [T M K] reads as (T, M, K) in either version.

Example::

    cap = read_mat(Path("capture.mat"), key="csi_trace")
"""

from __future__ import annotations

import struct
import zipfile
from pathlib import Path

import numpy as np

from rfwm.capture.binary import corrupt, read_bytes, truncated
from rfwm.capture.capture import CsiCapture
from rfwm.infra.errors import InputError
from rfwm.infra.io import NPY_MAGIC, ZIP_MAGIC, load_array

CSI_KEYS = ("csi", "series", "CSI", "H")
TIME_KEYS = ("timestamps_s", "timestamps", "timestamp", "t")
RATE_KEYS = ("fs", "sample_rate_hz")
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
MAT5_TEXT = b"MATLAB 5.0 MAT-file"
MAT73_TEXT = b"MATLAB 7.3 MAT-file"


def is_zip(head: bytes) -> bool:
    return head[:4] == ZIP_MAGIC


def is_mat5(head: bytes) -> bool:
    return head.startswith(MAT5_TEXT) and not is_mat73(head)


def is_mat73(head: bytes) -> bool:
    return head.startswith(MAT73_TEXT) or (head[:10].startswith(b"MATLAB") and head[512:520] == HDF5_MAGIC)


def is_hdf5(head: bytes) -> bool:
    return head[:8] == HDF5_MAGIC or head[512:520] == HDF5_MAGIC


def _capture(path: Path, fmt: str, arrays: dict, key: str | None, where: str) -> CsiCapture:
    """The capture of the CSI array chosen from ``arrays`` ({name: array}) and its siblings."""
    csi = _pick(path, arrays, key, where)
    t = next((np.asarray(arrays[k], dtype=np.float64).ravel() for k in TIME_KEYS if k in arrays), None)
    if t is not None and len(t) != csi.shape[0]:
        raise InputError(f"{path}: {len(t)} time stamps for {csi.shape[0]} samples on axis 0")
    rate = next((float(np.asarray(arrays[k]).ravel()[0]) for k in RATE_KEYS if k in arrays), None)
    if rate is None and "dt" in arrays:
        dt = float(np.asarray(arrays["dt"]).ravel()[0])
        rate = 1.0 / dt if dt > 0 else None
    axes = ("time",) + tuple(f"axis {i}" for i in range(1, csi.ndim))
    return CsiCapture(csi=csi, source=path, format=fmt, timestamps_s=t, declared_rate_hz=rate, axes=axes)


def _pick(path: Path, arrays: dict, key: str | None, where: str) -> np.ndarray:
    numeric = {k: v for k, v in arrays.items() if isinstance(v, np.ndarray) and v.ndim >= 1 and v.size > 1}
    if key is None:
        key = next((k for k in CSI_KEYS if k in numeric), None)
        if key is None and len(numeric) == 1:
            key = next(iter(numeric))
    if key is None or key not in arrays:
        want = repr(key) if key is not None else "one of " + ", ".join(CSI_KEYS)
        raise InputError(f"{path}: no {where} named {want}; found {', '.join(sorted(arrays)) or 'none'} (use --key)")
    x = np.asarray(arrays[key])
    if x.dtype.hasobject or not np.issubdtype(x.dtype, np.number) or x.ndim < 1 or x.size == 0:
        raise InputError(f"{path}: {where} {key!r} is not a numeric (T, ...) array (dtype {x.dtype}, shape {x.shape})")
    if not np.all(np.isfinite(x)):
        raise InputError(f"{path}: {where} {key!r} contains NaN/Inf values")
    return x


def read_numpy(path: Path, key: str | None = None) -> CsiCapture:
    """A ``.npy`` array, or the ``key`` (default ``csi``/``series``) member of a ``.npz``
    with its ``timestamps``/``dt`` siblings."""
    head = read_bytes(path)[:6]
    if head == NPY_MAGIC:
        _check_npy_size(path)
        return _capture(path, "npy", {"csi": load_array(path)}, None, "array")
    if head[:4] != ZIP_MAGIC:
        raise InputError(f"{path}: not a .npy or .npz file (bad magic bytes {head!r})")
    x = load_array(path, key=key, default_keys=("csi", "series"))
    try:
        with np.load(path, allow_pickle=False) as npz:
            extra = {k: npz[k] for k in npz.files if k in TIME_KEYS + RATE_KEYS + ("dt",)}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: corrupt .npz ({exc})") from None
    return _capture(path, "npz", {"csi": x, **extra}, "csi", "array")


def _check_npy_size(path: Path) -> None:
    """A .npy whose data is shorter than its header says is refused at the byte it ends."""
    with open(path, "rb") as fh:
        try:
            version = np.lib.format.read_magic(fh)
            read_header = (
                np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            )
            shape, _, dtype = read_header(fh)
        except ValueError as exc:
            raise corrupt(path, 0, f".npy header ({exc})") from None
        start = fh.tell()
    want = int(np.prod(shape)) * dtype.itemsize
    have = path.stat().st_size - start
    if have < want:
        raise InputError(
            f"{path}: corrupt .npy, truncated at byte {start + have}: data of shape {shape} {dtype} "
            f"needs {want} bytes, {have} left"
        )


def read_mat(path: Path, key: str | None = None) -> CsiCapture:
    """A MATLAB v5 (scipy) or v7.3 (h5py) .mat file's ``key`` variable."""
    data = read_bytes(path)
    if is_mat73(data[:1024]):
        return read_hdf5(path, key, fmt="mat73")
    if not data.startswith(b"MATLAB"):
        raise InputError(f"{path}: not a MATLAB .mat file (no 'MATLAB ... MAT-file' header)")
    _walk_mat5(path, data)
    import scipy.io

    try:
        arrays = scipy.io.loadmat(path, squeeze_me=False)
    except Exception as exc:  # scipy raises ValueError/TypeError/zlib errors on broken files
        raise InputError(f"{path}: scipy could not read this MAT file ({str(exc).splitlines()[0]})") from None
    arrays = {k: v for k, v in arrays.items() if not k.startswith("__")}
    arrays = {k: (v.ravel() if k in TIME_KEYS and isinstance(v, np.ndarray) else v) for k, v in arrays.items()}
    return _capture(path, "mat", arrays, key, "variable")


def _walk_mat5(path: Path, data: bytes) -> None:
    """The top-level data elements of a MAT v5 file (128-byte header, then 8-byte tags
    (type, bytes) and 8-byte-aligned data) must fit the file."""
    need_header = 128
    if len(data) < need_header:
        raise truncated(path, len(data), "MAT-file header", need_header, len(data))
    order = "<" if data[126:128] == b"IM" else ">"
    pos = need_header
    while pos < len(data):
        if len(data) - pos < 8:
            raise truncated(path, pos, "MAT data element tag", 8, len(data) - pos)
        kind, size = struct.unpack_from(order + "II", data, pos)
        if kind >> 16:  # small element: data packed into the tag
            pos += 8
            continue
        padded = size if kind == 15 else (size + 7) // 8 * 8  # miCOMPRESSED is not padded
        if pos + 8 + size > len(data):
            raise truncated(path, pos, f"MAT data element of {size} bytes", 8 + size, len(data) - pos)
        pos += 8 + padded


def read_hdf5(path: Path, key: str | None = None, fmt: str = "hdf5") -> CsiCapture:
    """The ``key`` dataset of an HDF5 file (or a MATLAB v7.3 .mat), with its sibling
    time stamp / rate datasets or attributes."""
    import h5py

    _check_hdf5_size(path)
    try:
        with h5py.File(path, "r") as f:
            arrays = _hdf5_arrays(f, fmt == "mat73")
            if key is not None and key not in arrays and key in f and isinstance(f[key], h5py.Dataset):
                arrays[key] = _hdf5_value(f[key], fmt == "mat73")
            attrs = {k: f.attrs[k] for k in RATE_KEYS + ("dt",) if k in f.attrs}
    except OSError as exc:
        raise InputError(f"{path}: h5py could not read this file ({str(exc).splitlines()[0]})") from None
    if key is None and not any(k in arrays for k in CSI_KEYS) and arrays:
        key = max(arrays, key=lambda k: arrays[k].size)
    return _capture(path, fmt, {**attrs, **arrays}, key, "dataset")


def _hdf5_arrays(f, matlab: bool) -> dict:
    """{name: array} of the root's datasets (MATLAB's #refs# and friends skipped)."""
    import h5py

    out = {}
    for name, obj in f.items():
        if isinstance(obj, h5py.Dataset) and not name.startswith("#"):
            value = _hdf5_value(obj, matlab)
            if value is not None:
                out[name] = value
    return out


def _hdf5_value(ds, matlab: bool) -> np.ndarray | None:
    x = ds[()]
    if not isinstance(x, np.ndarray):
        x = np.asarray(x)
    if x.dtype.names:
        names = {n.lower(): n for n in x.dtype.names}
        re, im = names.get("real", names.get("r")), names.get("imag", names.get("i"))
        if re is None or im is None:
            return None
        x = x[re] + 1j * x[im]
    if not np.issubdtype(x.dtype, np.number):
        return None
    return np.ascontiguousarray(x.T) if matlab else x


def _check_hdf5_size(path: Path) -> None:
    """An HDF5 file shorter than the end-of-file address its superblock records is refused
    at the byte it ends."""
    data = read_bytes(path)
    base = 0 if data[:8] == HDF5_MAGIC else 512 if data[512:520] == HDF5_MAGIC else None
    if base is None:
        raise corrupt(path, 0, "no HDF5 signature at byte 0 or 512")
    if len(data) < base + 12:
        raise truncated(path, len(data), "HDF5 superblock", base + 12, len(data))
    version = data[base + 8]
    offsets = data[base + 13] if version < 2 else data[base + 9]
    pos = base + {0: 24, 1: 28}.get(version, 12) + 2 * offsets  # after the base and extension addresses
    if offsets not in (2, 4, 8) or len(data) < pos + offsets:
        raise corrupt(path, base, f"HDF5 superblock version {version} with {offsets}-byte offsets")
    eof = int.from_bytes(data[pos : pos + offsets], "little")  # the file's size as written
    if len(data) < eof:
        raise InputError(f"{path}: truncated at byte {len(data)}: its HDF5 superblock records {eof} bytes")
