"""Atheros CSI Tool logs, ``.dat``, read with ``csiread.Atheros``.

Each record: a uint16 length L (= 25 + csi_len + payload_len), a 25-byte header
(timestamp uint64 in microseconds, csi_len uint16, channel uint16 in MHz, err_info,
noise_floor, rate, bandwidth (0: 20 MHz, 1: 40 MHz), num_tones (56 or 114), nr, nc,
rssi, rssi_1/2/3 (one byte each), payload_len uint16), csi_len bytes of CSI and the
payload. The CSI is a bit stream of signed 10-bit values, least significant bit first:
for each tone, receive and transmit chain, the imaginary then the real part. The header's
integers are in the byte order of the machine that logged them (big-endian on the MIPS
routers the tool runs on, little-endian on a PC): it is told from the first record.

Output: (T, nr * nc, num_tones) complex64; records without CSI (csi_len 0) are skipped.

Example::

    cap = read_atheros(Path("ath.dat"))     # cap.csi.shape == (T, 6, 56) for 3 x 2 chains
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from rfwm.capture.binary import corrupt, need, parser_failed, read_bytes
from rfwm.capture.capture import CsiCapture, link_labels, most_common

HEADER = 25
BUFFER = 4096  # csiread reads CSI and payload into buffers of this size
TONES = (56, 114)


def csi_bytes(tones: int, n_rx: int, n_tx: int) -> int:
    """Bytes of CSI for ``tones`` x ``n_rx`` x ``n_tx`` complex values of 2 x 10 bits."""
    return tones * n_rx * n_tx * 20 // 8


def byte_order(head: bytes) -> str | None:
    """``'<'`` or ``'>'``: the order in which the first record's lengths add up, or None."""
    if len(head) < 2 + HEADER:
        return None
    for order in ("<", ">"):
        length = struct.unpack_from(order + "H", head)[0]
        csi_len = struct.unpack_from(order + "H", head, 2 + 8)[0]
        payload_len = struct.unpack_from(order + "H", head, 2 + 23)[0]
        tones, n_rx, n_tx = head[2 + 16], head[2 + 17], head[2 + 18]
        if length == HEADER + csi_len + payload_len and (csi_len == 0 or csi_len == csi_bytes(tones, n_rx, n_tx)):
            return order
    return None


def looks_like(head: bytes) -> bool:
    return byte_order(head) is not None


def scan(path: Path, data: bytes, order: str) -> list[tuple[int, int, int] | None]:
    """Walk the records: (tones, nr, nc) of each, None for a record without CSI; refuses
    a short or malformed record, naming its byte offset."""
    pos, layouts = 0, []
    while pos < len(data):
        need(path, data, pos, 2 + HEADER, "record header")
        length = struct.unpack_from(order + "H", data, pos)[0]
        csi_len = struct.unpack_from(order + "H", data, pos + 10)[0]
        payload_len = struct.unpack_from(order + "H", data, pos + 25)[0]
        if length != HEADER + csi_len + payload_len:
            raise corrupt(path, pos, f"record length {length} != 25 + csi_len {csi_len} + payload_len {payload_len}")
        need(path, data, pos + 2, length, "record")
        if csi_len > BUFFER or payload_len > BUFFER:
            raise corrupt(path, pos, f"csi_len {csi_len} / payload_len {payload_len} over {BUFFER} bytes")
        layouts.append(_check_csi(path, data, pos, csi_len) if csi_len else None)
        pos += 2 + length
    if not any(layouts):
        raise corrupt(path, 0, "no record carries CSI: not an Atheros CSI Tool log")
    return layouts


def _check_csi(path: Path, data: bytes, pos: int, csi_len: int) -> tuple[int, int, int]:
    tones, n_rx, n_tx = data[pos + 2 + 16], data[pos + 2 + 17], data[pos + 2 + 18]
    if tones not in TONES or not (1 <= n_rx <= 3 and 1 <= n_tx <= 3):
        raise corrupt(path, pos, f"record with num_tones={tones} nr={n_rx} nc={n_tx} (56/114 tones, 1-3 chains)")
    if csi_len != csi_bytes(tones, n_rx, n_tx):
        raise corrupt(path, pos, f"csi_len {csi_len} for {tones} tones x {n_rx} x {n_tx}")
    return tones, n_rx, n_tx


def read_atheros(path: Path, key: str | None = None) -> CsiCapture:
    """An Atheros CSI Tool log as (T, nr * nc, tones) complex64 CSI with time stamps."""
    import csiread

    data = read_bytes(path)
    order = byte_order(data)
    if order is None:
        raise corrupt(path, 0, "first record's lengths do not add up in either byte order: not an Atheros log")
    layouts = scan(path, data, order)
    keep, (tones, n_rx, n_tx) = most_common([x for x in layouts if x is not None])
    has_csi = np.array([x is not None for x in layouts])
    keep_all = np.zeros(len(layouts), bool)
    keep_all[np.flatnonzero(has_csi)[keep]] = True
    try:
        log = csiread.Atheros(
            str(path),
            nrxnum=max(x[1] for x in layouts if x),
            ntxnum=max(x[2] for x in layouts if x),
            tones=max(x[0] for x in layouts if x),
            if_report=False,
            bufsize=len(layouts),
        )
        log.read(endian="little" if order == "<" else "big")
    except Exception as exc:
        raise parser_failed(path, "Atheros", exc) from None
    csi = np.asarray(log.csi)[keep_all][:, :tones, :n_rx, :n_tx]
    csi = np.ascontiguousarray(np.transpose(csi, (0, 2, 3, 1))).reshape(len(csi), n_rx * n_tx, tones)
    bandwidth = 40 if int(np.asarray(log.bandWidth)[keep_all][0]) else 20
    return CsiCapture(
        csi=csi.astype(np.complex64),
        source=path,
        format="atheros",
        timestamps_s=np.asarray(log.timestamp)[keep_all].astype(np.float64) * 1e-6,
        axes=("time", "antenna link", "subcarrier"),
        antennas=link_labels(n_rx, n_tx),
        info={
            "device": "Atheros (CSI Tool)",
            "bandwidth_mhz": bandwidth,
            "channel_mhz": int(np.asarray(log.tx_channel)[keep_all][0]),
            "byte_order": "little" if order == "<" else "big",
            "records_without_csi": int(np.count_nonzero(~has_csi)),
            "records_skipped_other_layout": int(np.count_nonzero(~keep)),
        },
    )
