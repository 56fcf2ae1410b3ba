"""Small capture files written in each tool's published byte layout, from a known array:
for tests, examples and checking a reader against a round trip.

Each writer takes integer-valued complex CSI in rfwm's layout, (T, M, K) (M antenna links
receive-major, K subcarriers), and time stamps in seconds, and writes what the capture
tool would have logged (the layouts are described in the reader modules).

Example::

    csi = (rng.integers(-100, 100, (50, 6, 30)) + 1j * rng.integers(-100, 100, (50, 6, 30)))
    write_intel(Path("walk.dat"), csi, n_rx=3, n_tx=2, timestamps_s=np.arange(50) * 0.01)
    np.array_equal(load_csi("walk.dat").csi, csi)          # True
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from rfwm.capture import atheros, intel, nexmon, picoscenes


def _bits(values: np.ndarray, width: int) -> np.ndarray:
    """The ``width``-bit two's-complement bits of ``values`` (N,), least significant first: (N, width)."""
    v = values.astype(np.int64) & ((1 << width) - 1)
    return ((v[:, None] >> np.arange(width)) & 1).astype(np.uint8)


def _us(timestamps_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(timestamps_s, dtype=np.float64) * 1e6).astype(np.int64)


def intel_payload(csi_t: np.ndarray, n_rx: int, n_tx: int) -> bytes:
    """The bit-packed CSI of one bfee record from (n_rx * n_tx, 30) int8-valued CSI."""
    per = csi_t.reshape(n_rx, n_tx, 30)
    rows = []
    for g in range(30):
        parts = [np.zeros(3, np.uint8)]
        for r in range(n_rx):
            for k in range(n_tx):
                parts += [_bits(np.array([per[r, k, g].real]), 8)[0], _bits(np.array([per[r, k, g].imag]), 8)[0]]
        rows.append(np.concatenate(parts))
    bits = np.concatenate(rows)
    size = intel.bfee_size(n_rx, n_tx)
    return np.packbits(np.r_[bits, np.zeros(8 * size - len(bits), np.uint8)], bitorder="little").tobytes()


def write_intel(path: Path, csi: np.ndarray, n_rx: int, n_tx: int, timestamps_s: np.ndarray) -> None:
    """An Intel 5300 log of (T, n_rx * n_tx, 30) CSI (values -128..127), antennas in order."""
    antenna_sel = sum(j << (2 * j) for j in range(n_rx))
    out = bytearray()
    for i, (row, ts) in enumerate(zip(csi, _us(timestamps_s))):
        payload = intel_payload(row, n_rx, n_tx)
        header = struct.pack(
            "<IHHBBBBBbBBHH", int(ts) % (1 << 32), i % 65536, 0, n_rx, n_tx, 40, 41, 42, -92, 30, antenna_sel,
            len(payload), 0x4101,
        )  # fmt: skip
        body = bytes([intel.BFEE]) + header + payload
        out += struct.pack(">H", len(body)) + body
    path.write_bytes(bytes(out))


def write_atheros(path: Path, csi: np.ndarray, n_rx: int, n_tx: int, timestamps_s: np.ndarray, order: str = ">"):
    """An Atheros CSI Tool log of (T, n_rx * n_tx, tones) CSI (values -512..511)."""
    tones = csi.shape[2]
    out = bytearray()
    for row, ts in zip(csi, _us(timestamps_s)):
        per = np.transpose(row.reshape(n_rx, n_tx, tones), (2, 0, 1)).ravel()  # tone, rx, tx
        pairs = np.stack([per.imag, per.real], axis=1).ravel()
        data = np.packbits(_bits(pairs, 10).ravel(), bitorder="little").tobytes()
        assert len(data) == atheros.csi_bytes(tones, n_rx, n_tx)
        payload = bytes(16)
        header = struct.pack(
            order + "QHHBBBBBBBBBBBH", int(ts), len(data), 2437, 0, 0, 0x8C, 0, tones, n_rx, n_tx, 40, 38, 39, 37,
            len(payload),
        )  # fmt: skip
        body = header + data + payload
        out += struct.pack(order + "H", len(body)) + body
    path.write_bytes(bytes(out))


def _udp(payload: bytes) -> bytes:
    """Ethernet (broadcast from NEXMON), IPv4 and UDP (port 5500 to 5500) headers + ``payload``."""
    ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 28 + len(payload), 0, 0, 1, 17, 0, bytes([10] * 4), bytes([255] * 4))
    words = struct.unpack(">10H", ip)
    s = sum(words)
    s = (s & 0xFFFF) + (s >> 16)
    ip = ip[:10] + struct.pack(">H", ~s & 0xFFFF) + ip[12:]
    udp = struct.pack(">HHHH", nexmon.PORT, nexmon.PORT, 8 + len(payload), 0)
    return b"\xff" * 6 + nexmon.SOURCE_MAC + b"\x08\x00" + ip + udp + payload


def pack_nexmon_floats(values: np.ndarray, mantissa_bits: int, exponent_bits: int) -> np.ndarray:
    """(n,) complex -> (n,) uint32 words of the bcm4358/bcm4366c0 packed-float layout
    (:mod:`rfwm.capture.nexmon`): per value the smallest exponent whose mantissas fit in
    ``mantissa_bits - 1`` bits; exact for values ``(a + jb) * 2**k`` with integer a, b that fit."""
    m, e_bits = mantissa_bits, exponent_bits
    re, im = values.real.astype(np.float64), values.imag.astype(np.float64)
    big = np.maximum(np.abs(re), np.abs(im))
    e = np.zeros(values.shape, np.int64)
    nz = big > 0
    e[nz] = np.frexp(big[nz])[1] - (m - 1)
    lo = -(1 << (e_bits - 1))
    e = np.clip(e, lo, -lo - 1)
    mr, mi = np.rint(np.abs(re) / np.exp2(e)).astype(np.int64), np.rint(np.abs(im) / np.exp2(e)).astype(np.int64)
    if (
        (mr >= 1 << (m - 1)).any()
        or (mi >= 1 << (m - 1)).any()
        or ((mr * np.exp2(e) != np.abs(re)) | (mi * np.exp2(e) != np.abs(im))).any()
    ):
        raise ValueError(f"a value has more than {m - 1} significant bits: not exact in the packed-float layout")
    words = (
        (re < 0).astype(np.int64) << (e_bits + 2 * m - 1)
        | mr << (e_bits + m)
        | (im < 0).astype(np.int64) << (e_bits + m - 1)
        | mi << e_bits
        | (e & ((1 << e_bits) - 1))
    )
    return words.astype(np.uint32)


def write_nexmon(
    path: Path,
    csi: np.ndarray,
    pairs: list[tuple[int, int]],
    timestamps_s: np.ndarray,
    float_layout: tuple[int, int] | None = None,
) -> None:
    """A nexmon_csi pcap of (T, len(pairs), nfft) CSI, one packet per (core, stream) pair
    and time step, sequence number = step: int16 values, or with ``float_layout`` (M, E)
    the packed floats of bcm4358 (9, 5) / bcm4366c0 (12, 6)."""
    out = bytearray(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1))
    for seq, (row, ts) in enumerate(zip(csi, _us(timestamps_s))):
        for (core, stream), values in zip(pairs, row):
            if float_layout is None:
                iq = np.stack([values.real, values.imag], axis=1).astype("<i2").tobytes()
            else:
                iq = pack_nexmon_floats(values, *float_layout).astype("<u4").tobytes()
            head = struct.pack(
                "<I6sHHHH", 0x11111111, b"\x00\x11\x22\x33\x44\x55", seq, core | stream << 3, 0xE02A, 0x4345
            )
            packet = _udp(head + iq)
            out += struct.pack("<IIII", int(ts) // 10**6, int(ts) % 10**6, len(packet), len(packet)) + packet
    path.write_bytes(bytes(out))


def write_esp32(path: Path, csi: np.ndarray, timestamps_s: np.ndarray, preamble: str = "") -> None:
    """An ESP32-CSI-Tool log of (T, 1, K) CSI (int8 values); ``preamble``: console lines before it."""
    lines = [preamble] if preamble else []
    for row, ts in zip(csi[:, 0], _us(timestamps_s)):
        values = " ".join(f"{int(v)}" for v in np.stack([row.imag, row.real], axis=1).ravel())
        fields = (
            f"CSI_DATA,STA,3C:71:BF:6D:2A:78,-73,11,1,0,1,1,1,0,0,0,0,-93,0,6,1,{int(ts) % (1 << 32)},0,101,0,0,0.0"
        )
        lines.append(f"{fields},{2 * row.size},[{values} ]\n")
    path.write_text("".join(lines))


def write_picoscenes(path: Path, csi: np.ndarray, n_rx: int, timestamps_s: np.ndarray) -> None:
    """A PicoScenes capture of QCA9300 HT20 frames, (T, n_rx, 56) CSI (values -512..511), one stream."""
    out = bytearray()
    for row, ts in zip(csi, _us(timestamps_s)):
        basic = struct.pack(
            "<HQhBHHBBBBbbbbb", 0x9300, int(ts), 5200, 1, 20, 800, 0, 1, 0, n_rx, -95, -40, -41, -42, -43
        )
        per = row.T.ravel()  # tone-major, receive chain fastest
        pairs = np.stack([per.imag, per.real], axis=1).ravel()
        data = np.packbits(_bits(pairs, 10).ravel(), bitorder="little").tobytes()
        csi_head = struct.pack(
            "<HbHQQIHBBBBhI", 0x9300, 1, 20, 5200 * 10**6, 20 * 10**6, 312500, 56, 1, n_rx, 0, 0, 0, len(data)
        )
        segments = _segment(b"RxSBasic", 1, basic) + _segment(b"CSI", 2, csi_head + data)
        mpdu = struct.pack("<HH6s6s6sH", 0x0008, 0, b"\xff" * 6, b"\x00\x16\xea\x12\x34\x56", b"\xff" * 6, 0) + bytes(8)
        frame = struct.pack("<IHB", picoscenes.MAGIC, 1, 2) + segments + mpdu
        out += struct.pack("<I", len(frame)) + frame
    path.write_bytes(bytes(out))


def _segment(name: bytes, version: int, body: bytes) -> bytes:
    rest = struct.pack("<B", len(name)) + name + struct.pack("<H", version) + body
    return struct.pack("<I", len(rest)) + rest


def write_mat73(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """A MATLAB v7.3 .mat (HDF5 with the 512-byte MATLAB header): arrays stored transposed,
    complex ones as (real, imag) compounds, as MATLAB writes them."""
    import h5py

    with h5py.File(path, "w", userblock_size=512) as f:
        for name, x in arrays.items():
            x = np.asarray(x)
            if np.iscomplexobj(x):
                dt = np.dtype([("real", np.float64), ("imag", np.float64)])
                stored = np.empty(x.shape[::-1], dt)
                stored["real"], stored["imag"] = x.real.T, x.imag.T
            else:
                stored = x.astype(np.float64).T
            f.create_dataset(name, data=stored).attrs["MATLAB_class"] = np.bytes_("double")
    header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 ."
    with open(path, "r+b") as fh:
        fh.write(header.ljust(116) + bytes(8) + struct.pack("<H", 0x0200) + b"IM" + bytes(512 - 128))
