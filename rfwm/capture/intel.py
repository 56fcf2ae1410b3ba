"""Intel 5300 (Linux 802.11n CSI Tool) logs, ``.dat``, read with ``csiread.Intel``.

The log is a sequence of records: a big-endian uint16 length L, then L bytes whose first
is a code. Code 0xbb is a beamforming-feedback (bfee) record: a 20-byte header
(timestamp_low uint32 LE in microseconds, bfee_count uint16, 2 reserved, Nrx, Ntx,
rssi_a/b/c, noise int8, agc, antenna_sel, payload length uint16 = 60 Nrx Ntx + 12,
rate_n_flags uint16) and the bit-packed CSI: for each of 30 subcarrier groups, 3 skipped
bits, then for each receive and transmit chain a signed 8-bit real and imaginary part,
least significant bit first. Other codes (0xc1: the MAC header) are skipped.

Output: (T, Nrx * Ntx, 30) complex64, receive chains in antenna order (antenna_sel
applied), the NIC's 8-bit values as they are (no RSSI/AGC scaling); time stamps from
timestamp_low, unwrapped at 2^32 us.

Example::

    cap = read_intel(Path("walk.dat"))     # cap.csi.shape == (T, 6, 30) for 3 x 2 chains
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from rfwm.capture.binary import corrupt, need, parser_failed, read_bytes
from rfwm.capture.capture import CsiCapture, link_labels, most_common, unwrap_counter

BFEE = 0xBB
HEADER = 20  # bfee header bytes after the code byte
BUFFER = 1024  # csiread reads a record's body into a buffer of this size
RATE_HT40 = 0x800  # rate_n_flags bit: 40 MHz channel


def bfee_size(n_rx: int, n_tx: int) -> int:
    """Bytes of bit-packed CSI in a bfee record (30 groups x (3 + 16 Nrx Ntx) bits)."""
    return 60 * n_rx * n_tx + 12


def subcarrier_groups(ht40: bool) -> np.ndarray:
    """The 30 subcarrier indices the 5300 reports (IEEE 802.11n grouping, Ng = 2 / 4)."""
    if ht40:
        return np.r_[np.arange(-58, -2, 4), -2, np.arange(2, 58, 4), 58]
    return np.r_[np.arange(-28, 0, 2), -1, np.arange(1, 28, 2), 28]


def looks_like(head: bytes) -> bool:
    """Whether ``head`` starts with a bfee or MAC-header record of plausible size."""
    if len(head) < 3 + HEADER:
        return False
    length, code = struct.unpack_from(">HB", head)
    if code == BFEE:
        n_rx, n_tx = head[3 + 8], head[3 + 9]
        size = struct.unpack_from("<H", head, 3 + 16)[0]
        return 1 <= n_rx <= 3 and 1 <= n_tx <= 3 and size == bfee_size(n_rx, n_tx) == length - 1 - HEADER
    return code == 0xC1 and 24 < length <= BUFFER + 1


def scan(path: Path, data: bytes) -> list[tuple[int, int]]:
    """Walk the records: (Nrx, Ntx) of each bfee record; refuses a short or malformed
    record, naming its byte offset."""
    pos, layouts = 0, []
    while pos < len(data):
        need(path, data, pos, 3, "record header")
        length, code = struct.unpack_from(">HB", data, pos)
        if length == 0:
            raise corrupt(path, pos, "record of length 0")
        need(path, data, pos + 2, length, f"record of code 0x{code:02x}")
        if code in (BFEE, 0xC1) and length - 1 > BUFFER:
            raise corrupt(path, pos, f"record of code 0x{code:02x} is {length} bytes, at most {BUFFER + 1}")
        if code == BFEE:
            layouts.append(_check_bfee(path, data, pos, length))
        pos += 2 + length
    if not layouts:
        raise corrupt(path, 0, "no bfee (code 0xbb) records: not an Intel 5300 CSI log")
    return layouts


def _check_bfee(path: Path, data: bytes, pos: int, length: int) -> tuple[int, int]:
    if length - 1 < HEADER:
        raise corrupt(path, pos, f"bfee record of {length} bytes, shorter than its {HEADER}-byte header")
    body = pos + 3
    n_rx, n_tx = data[body + 8], data[body + 9]
    size = struct.unpack_from("<H", data, body + 16)[0]
    if not (1 <= n_rx <= 3 and 1 <= n_tx <= 3):
        raise corrupt(path, pos, f"bfee record with Nrx={n_rx} Ntx={n_tx} (1-3 each)")
    if size != bfee_size(n_rx, n_tx) or length - 1 - HEADER < size:
        raise corrupt(path, pos, f"bfee payload of {size} bytes for Nrx={n_rx} Ntx={n_tx}")
    perm = [(data[body + 15] >> (2 * j)) & 3 for j in range(n_rx)]
    if max(perm) > 2 or len(set(perm)) != n_rx:
        raise corrupt(path, pos, f"bfee antenna_sel 0x{data[body + 15]:02x} is no permutation of {n_rx} antennas")
    return n_rx, n_tx


def read_intel(path: Path, key: str | None = None) -> CsiCapture:
    """An Intel 5300 log as (T, Nrx * Ntx, 30) complex64 CSI with time stamps."""
    import csiread

    layouts = scan(path, read_bytes(path))
    keep, (n_rx, n_tx) = most_common(layouts)
    try:
        log = csiread.Intel(
            str(path),
            nrxnum=3,  # csiread places chain j at antenna perm[j] of 3
            ntxnum=max(t for _, t in layouts),
            if_report=False,
            bufsize=len(layouts),
        )
        log.read()
    except Exception as exc:  # csiread raises bare Exception/ValueError on broken packets
        raise parser_failed(path, "Intel 5300", exc) from None
    csi = _antenna_order(np.asarray(log.csi)[keep], np.asarray(log.perm)[keep], n_rx, n_tx)
    ticks = unwrap_counter(np.asarray(log.timestamp_low)[keep], 32)
    ht40 = bool(np.asarray(log.rate)[keep][0] & RATE_HT40)
    dropped = int(np.count_nonzero((np.diff(np.asarray(log.bfee_count)[keep].astype(np.int64)) % 65536) > 1))
    return CsiCapture(
        csi=csi.astype(np.complex64),
        source=path,
        format="intel",
        timestamps_s=ticks * 1e-6,
        axes=("time", "antenna link", "subcarrier"),
        antennas=link_labels(n_rx, n_tx),
        subcarriers=subcarrier_groups(ht40),
        info={
            "device": "Intel 5300",
            "bandwidth_mhz": 40 if ht40 else 20,
            "bfee_count_gaps": dropped,
            "records_skipped_other_layout": int(np.count_nonzero(~keep)),
        },
    )


def _antenna_order(csi: np.ndarray, perm: np.ndarray, n_rx: int, n_tx: int) -> np.ndarray:
    """(T, n_rx * n_tx, 30) from csiread's (T, 30, 3, Ntx max), whose receive axis holds
    chain j at antenna perm[j]: the antennas used, in antenna order."""
    if n_rx == csi.shape[2]:
        rows = csi[:, :, :, :n_tx]
    else:
        used = np.sort(perm[:, :n_rx], axis=1)  # (T, n_rx) antenna indices
        rows = np.take_along_axis(csi[:, :, :, :n_tx], used[:, None, :, None], axis=2)
    return np.ascontiguousarray(np.transpose(rows, (0, 2, 3, 1))).reshape(len(csi), n_rx * n_tx, csi.shape[1])
