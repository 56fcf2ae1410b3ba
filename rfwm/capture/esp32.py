"""ESP32-CSI-Tool logs, ``.csv``, read with ``csiread.ESP32``.

One line per packet: ``CSI_DATA`` and 24 comma-separated fields (role, mac, rssi, rate,
sig_mode, mcs, bandwidth, smoothing, not_sounding, aggregation, stbc, fec_coding, sgi,
noise_floor, ampdu_cnt, channel, secondary_channel, local_timestamp (microseconds, 32-bit),
ant, sig_len, rx_state, real_time_set, real_timestamp, len), then the CSI as
``[i0 r0 i1 r1 ... ]``: signed integers, imaginary part first, for each subcarrier. Other
lines of the serial console (boot messages, a header row) are skipped.

Output: (T, 1, K) complex64 with K = half the integers per line; time stamps from
local_timestamp, unwrapped at 2^32 us.

Example::

    cap = read_esp32(Path("esp32.csv"))      # cap.csi.shape == (T, 1, 64)
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from rfwm.capture.binary import corrupt, parser_failed, read_bytes, truncated
from rfwm.capture.capture import CsiCapture, unwrap_counter

PREFIX = b"CSI_DATA"
FIELDS = 25  # comma-separated fields before the CSI list
TIMESTAMP_FIELD = 18


def looks_like(head: bytes) -> bool:
    return any(line.startswith(PREFIX) for line in head.splitlines()[:50])


def csi_lines(path: Path, data: bytes) -> list[bytes]:
    """The CSI_DATA lines, each ending ``]``; refuses a cut or malformed line, or one whose
    number of CSI values differs from the first, naming its byte offset."""
    lines, pos, width = [], 0, None
    for raw in data.splitlines(keepends=True):
        line = raw.rstrip(b"\r\n")
        if line.startswith(PREFIX):
            values = _check_line(path, pos, line, raw, data)
            if width is not None and values != width:
                raise corrupt(path, pos, f"line with {values} CSI integers after lines with {width}")
            width = values
            lines.append(line)
        pos += len(raw)
    if not lines:
        raise corrupt(path, 0, "no CSI_DATA lines: not an ESP32-CSI-Tool log")
    return lines


def _check_line(path: Path, pos: int, line: bytes, raw: bytes, data: bytes) -> int:
    head, bracket, tail = line.partition(b"[")
    if not bracket or not tail.endswith(b"]"):
        if pos + len(raw) == len(data):
            raise truncated(path, pos, "last CSI_DATA line (no closing ']')", len(line) + 1, len(line))
        raise corrupt(path, pos, "CSI_DATA line without a [ ... ] CSI list")
    if head.count(b",") != FIELDS:
        raise corrupt(path, pos, f"CSI_DATA line with {head.count(b',') + 1} fields before the CSI, not {FIELDS + 1}")
    try:
        values = [int(v) for v in tail[:-1].split()]
        int(head.split(b",")[TIMESTAMP_FIELD])
    except ValueError:
        raise corrupt(path, pos, "CSI_DATA line with a value that is not an integer") from None
    if not values or len(values) % 2:
        raise corrupt(path, pos, f"CSI_DATA line with {len(values)} CSI integers (an even number > 0)")
    return len(values)


def read_esp32(path: Path, key: str | None = None) -> CsiCapture:
    """An ESP32-CSI-Tool log as (T, 1, K) complex64 CSI with time stamps."""
    import csiread

    lines = csi_lines(path, read_bytes(path))
    width = len(lines[0].partition(b"[")[2][:-1].split())
    with tempfile.TemporaryDirectory() as tmp:  # the CSI lines alone, one "...]\n" each, as csiread expects
        clean = Path(tmp) / "csi.csv"
        clean.write_bytes(b"".join(_normalised(line) + b"\n" for line in lines))
        try:
            log = csiread.ESP32(str(clean), if_report=False, maxlen=width)
            log.read()
        except Exception as exc:
            raise parser_failed(path, "ESP32", exc) from None
    csi = np.asarray(log.csi).astype(np.complex64)[:, None, :]
    ticks = unwrap_counter(np.asarray(log.local_timestamp), 32)
    return CsiCapture(
        csi=csi,
        source=path,
        format="esp32",
        timestamps_s=ticks * 1e-6,
        axes=("time", "antenna", "subcarrier"),
        antennas=("ant0",),
        info={"device": "ESP32 (ESP32-CSI-Tool)", "channel": int(np.asarray(log.channel)[0])},
    )


def _normalised(line: bytes) -> bytes:
    """``...,[a b c ]``: every CSI integer followed by one space (csiread pads by counting them)."""
    head, _, tail = line.partition(b"[")
    return head + b"[" + b"".join(v + b" " for v in tail[:-1].split()) + b"]"
