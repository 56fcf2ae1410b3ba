"""PicoScenes captures, ``.csi``, read with ``csiread.Picoscenes``.

A sequence of frames, little-endian: frameLength (uint32, the bytes after it), magic
0x20150315 (uint32), frameVersion 1 (uint16), numRxSegments (uint8), the segments, then
the MPDU (an 802.11 MAC header of 24 bytes and the frame body). Each segment is
segmentLength (uint32, the bytes after it), a name (uint8 length + characters), a
version (uint16) and its body. ``RxSBasic`` holds the hardware time stamp (uint64 us
after deviceType); ``CSI`` holds the device type, packet format, bandwidth, carrier and
sampling rate, numTones, numTx, numRx, numESS, antSel, the subcarrier offset and
csiBufferLength, then the device's CSI encoding (QCA9300: packed 10-bit imaginary/real
pairs; IWL5300: the bfee bit packing; AX200/AX210: int16 pairs; USRP: float64 matrix).

Output: (T, numRx * streams, numTones) complex64, with the subcarrier indices PicoScenes
records; frames without a CSI segment are skipped.

Example::

    cap = read_picoscenes(Path("rx.csi"))     # cap.csi.shape == (T, 3, 56) for QCA9300 1 x 3
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from rfwm.capture.binary import corrupt, need, parser_failed, read_bytes
from rfwm.capture.capture import CsiCapture, link_labels, most_common

MAGIC = 0x20150315
MAC_HEADER = 24
DEVICES = {0x9300: "QCA9300", 0x5300: "IWL5300", 0x2000: "AX200", 0x2100: "AX210", 0x1234: "USRP"}
# CSI segment header: (struct format up to numESS, bytes before csiBufferLength ends) by version
CSI_HEADER = {1: ("<HbHQQIHBBB", 35), 2: ("<HbHQQIHBBB", 37), 3: ("<HbHQQIHBBB", 39), 4: ("<HBbHQQIHBBB", 40)}


def looks_like(head: bytes) -> bool:
    return len(head) >= 11 and struct.unpack_from("<I", head, 4)[0] == MAGIC


def _segments(path: Path, data: bytes, pos: int, end: int, count: int) -> tuple[dict, int]:
    """{name: (version, body offset, body end)} of ``count`` segments from ``pos``; the offset after them."""
    found = {}
    for _ in range(count):
        if end - pos < 7:
            raise corrupt(path, pos, "segment header runs past the end of its frame")
        length, name_len = struct.unpack_from("<IB", data, pos)
        body = pos + 5 + name_len + 2
        if pos + 4 + length > end or body > pos + 4 + length:
            raise corrupt(path, pos, f"segment of {length} bytes runs past the end of its frame")
        name = data[pos + 5 : pos + 5 + name_len].decode("latin-1")
        found[name] = (struct.unpack_from("<H", data, body - 2)[0], body, pos + 4 + length)
        pos += 4 + length
    return found, pos


def csi_shape(path: Path, data: bytes, seg: tuple[int, int, int], pos: int) -> tuple[int, int, int, int]:
    """(device type, tones, rx, streams) of a CSI segment."""
    version, body, end = seg
    if version not in CSI_HEADER:
        raise corrupt(path, pos, f"CSI segment version {version} (1-4 are read)")
    fmt, size = CSI_HEADER[version]
    if end - body < size:
        raise corrupt(path, pos, "CSI segment shorter than its header")
    fields = struct.unpack_from(fmt, data, body)
    device, tones, n_tx, n_rx, n_ess = fields[0], fields[-4], fields[-3], fields[-2], fields[-1]
    buffer = struct.unpack_from("<I", data, body + size - 4)[0]
    if body + size + buffer > end or device not in DEVICES or not (tones and n_rx and n_tx + n_ess):
        raise corrupt(path, pos, f"CSI segment (device 0x{device:x}, {tones} tones, {buffer}-byte buffer)")
    streams = n_tx + n_ess
    if device == 0x9300:
        streams = buffer // (140 if fields[2 if version < 4 else 3] == 20 else 285) // n_rx
    elif device == 0x5300:
        streams = (buffer - 12) // 60 // n_rx
    return device, tones, n_rx, streams


def scan(path: Path, data: bytes) -> list[tuple[int, int, int, int] | None]:
    """Walk the frames: the CSI layout (device, tones, rx, streams) of each, None for a
    frame without CSI; refuses a cut or malformed frame, naming its byte offset."""
    pos, layouts = 0, []
    while pos < len(data):
        need(path, data, pos, 11, "frame header")
        length, magic, version, n_seg = struct.unpack_from("<IIHB", data, pos)
        if magic != MAGIC or version != 1:
            raise corrupt(path, pos + 4, f"frame magic 0x{magic:08x} version {version} (0x{MAGIC:08x}, 1)")
        need(path, data, pos + 4, length, "frame")
        end = pos + 4 + length
        segments, mpdu = _segments(path, data, pos + 11, end, n_seg)
        _check_tx_segments(path, data, mpdu + MAC_HEADER, end)
        layouts.append(csi_shape(path, data, segments["CSI"], pos) if "CSI" in segments else None)
        pos = end
    if not any(layouts):
        raise corrupt(path, 0, "no frame carries a CSI segment")
    return layouts


def _check_tx_segments(path: Path, data: bytes, pos: int, end: int) -> None:
    """The optional PicoScenes transmitter header after the MAC header must frame cleanly."""
    if end - pos >= 16 and struct.unpack_from("<I", data, pos)[0] == MAGIC:
        _segments(path, data, pos + 16, end, data[pos + 10])


def read_picoscenes(path: Path, key: str | None = None) -> CsiCapture:
    """A PicoScenes capture as (T, rx * streams, tones) complex64 CSI with time stamps."""
    import csiread

    layouts = scan(path, read_bytes(path))
    keep, (device, tones, n_rx, streams) = most_common([x for x in layouts if x is not None])
    rows = np.flatnonzero([x is not None for x in layouts])[keep]
    size = [max(x[i] for x in layouts if x) for i in (1, 2, 3)]
    try:
        cap = csiread.Picoscenes(str(path), {"CSI": size}, if_report=False, bufsize=len(layouts))
        cap.read()
    except Exception as exc:
        raise parser_failed(path, "PicoScenes", exc) from None
    raw = cap.raw[rows]
    csi = raw["CSI"]["CSI"][:, :tones, :n_rx, :streams]
    csi = np.ascontiguousarray(np.transpose(csi, (0, 2, 3, 1))).reshape(len(raw), n_rx * streams, tones)
    info = raw["CSI"]["Info"][0]
    return CsiCapture(
        csi=csi.astype(np.complex64),
        source=path,
        format="picoscenes",
        timestamps_s=raw["RxSBasic"]["Timestamp"].astype(np.float64) * 1e-6,
        axes=("time", "antenna link", "subcarrier"),
        antennas=link_labels(n_rx, streams, tx="ss"),
        subcarriers=np.asarray(raw["CSI"]["SubcarrierIndex"][0][:tones]).astype(np.int64),
        info={
            "device": DEVICES[device],
            "bandwidth_mhz": int(info["CBW"]),
            "carrier_hz": int(info["CarrierFreq"]),
            "frames_without_csi": sum(x is None for x in layouts),
            "frames_skipped_other_layout": int(np.count_nonzero(~keep)),
        },
    )
