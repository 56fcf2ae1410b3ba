"""Nexmon CSI captures (nexmon_csi), ``.pcap``, read with ``csiread.Nexmon``.

A libpcap file (24-byte global header, magic 0xa1b2c3d4 or 0xa1b23c4d for nanosecond
stamps, either byte order; Ethernet link type) of the UDP packets the firmware sends to
port 5500 from the MAC address ``NEXMON`` (4e:45:58:4d:4f:4e). After the 42 bytes of
Ethernet, IPv4 and UDP headers each payload holds: magic 0x11111111 (uint32), the source
MAC of the frame measured (6), its sequence number (uint16), core and spatial stream
(uint16: bits 0-2 core, 3-5 stream), chanspec (uint16), chip version (uint16), then
nfft = 3.2 x bandwidth complex values. One packet carries one core/stream pair; packets
with the same sequence number form one time step.

The value format depends on the chip: ``nexmon`` reads int16 real and imaginary parts
(bcm43455c0 on the Raspberry Pi, bcm4339 on the Nexus 5), ``nexmon-4358`` and
``nexmon-4366c0`` the chips' packed floating-point words: one 32-bit word per subcarrier
holding a shared two's-complement exponent e (bits 0..E-1), then the imaginary and the real
part as M-1 mantissa bits each with a sign bit above them (bcm4358: M = 9, E = 5; bcm4366c0:
M = 12, E = 6), the value ``(+-m_re +- j m_im) * 2**e``. csiread scales every packet by its
own power of two (nexmon_csi's autoscale to 10 significant bits, ``2**(10 - maxbit)``);
the reader undoes that factor, read from the same words, so that consecutive packets share
one scale and a time series of them keeps its amplitude.

Output: (T, pairs, nfft) complex64, the M axis ordered by core then stream (labels
``core0-ss1``), subcarriers in FFT order; time steps missing a pair are skipped.

Example::

    cap = read_nexmon(Path("pi4.pcap"))          # (T, 4, 256) for 4 cores x 1 stream at 80 MHz
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from rfwm.capture.binary import corrupt, need, parser_failed, read_bytes
from rfwm.capture.capture import CsiCapture

PCAP_MAGIC = {
    b"\xd4\xc3\xb2\xa1": ("<", False),
    b"\xa1\xb2\xc3\xd4": (">", False),
    b"\x4d\x3c\xb2\xa1": ("<", True),
    b"\xa1\xb2\x3c\x4d": (">", True),
}
SOURCE_MAC = b"NEXMON"
PORT = 5500
UDP_HEADERS = 42  # Ethernet 14 + IPv4 20 + UDP 8
NEXMON_HEADER = 18
BUFFER = 4096  # csiread reads a packet's CSI into a buffer of this size
CHIPS = {"nexmon": "43455c0", "nexmon-4358": "4358", "nexmon-4366c0": "4366c0"}
BANDWIDTHS = {64: 20, 128: 40, 256: 80}
#: the packed-float chips' (mantissa bits M, exponent bits E)
FLOAT_LAYOUTS = {"nexmon-4358": (9, 5), "nexmon-4366c0": (12, 6)}
AUTOSCALE_BITS = 10  # nexmon_csi's unpack_float normalises each packet to this many bits


def autoscale_shift(words: np.ndarray, mantissa_bits: int, exponent_bits: int) -> np.ndarray:
    """(packets,) the power of two nexmon_csi's float unpacking multiplies each packet of
    ``words`` (packets, nfft) uint32 by: ``10 - maxbit``, maxbit the largest
    ``e + floor(log2(m_re | m_im))`` over the packet's nonzero values."""
    m, e_bits = mantissa_bits, exponent_bits
    w = words.astype(np.int64)
    mask = (1 << (m - 1)) - 1
    x = ((w >> (e_bits + m)) & mask) | ((w >> e_bits) & mask)
    e = w & ((1 << e_bits) - 1)
    e = np.where(e >= 1 << (e_bits - 1), e - (1 << e_bits), e)
    top = np.where(x > 0, e + np.frexp(x.astype(np.float64))[1] - 1, -(1 << (e_bits - 1)))
    return AUTOSCALE_BITS - top.max(axis=1)


def looks_like(head: bytes) -> bool:
    return head[:4] in PCAP_MAGIC


def is_csi_packet(packet: bytes) -> bool:
    """A nexmon_csi UDP packet: source MAC ``NEXMON`` or UDP destination port 5500."""
    if len(packet) < UDP_HEADERS:
        return False
    return packet[6:12] == SOURCE_MAC or struct.unpack_from(">H", packet, 36)[0] == PORT


def scan(path: Path, data: bytes) -> tuple[int, int, list[int]]:
    """Walk the pcap records: (packets, CSI values per packet, byte offset of each CSI
    packet's values); refuses a short record, a short CSI packet or one whose size
    differs, naming its byte offset."""
    need(path, data, 0, 24, "pcap global header")
    order, _ = PCAP_MAGIC[data[:4]]
    if struct.unpack_from(order + "I", data, 20)[0] != 1:
        raise corrupt(path, 20, "pcap link type is not Ethernet (1)")
    pos, packets, nfft, values = 24, 0, None, []
    while pos < len(data):
        need(path, data, pos, 16, "pcap record header")
        caplen = struct.unpack_from(order + "I", data, pos + 8)[0]
        need(path, data, pos + 16, caplen, "pcap packet")
        packet = data[pos + 16 : pos + 16 + caplen]
        if caplen < UDP_HEADERS:
            raise corrupt(path, pos, f"packet of {caplen} bytes, shorter than its Ethernet/IPv4/UDP headers")
        if is_csi_packet(packet):
            nfft = _check_csi(path, pos, packet, nfft)
            values.append(pos + 16 + UDP_HEADERS + NEXMON_HEADER)
        packets += 1
        pos += 16 + caplen
    if nfft is None:
        raise corrupt(path, 24, f"no nexmon_csi packets (source MAC NEXMON, UDP port {PORT})")
    return packets, nfft, values


def _check_csi(path: Path, pos: int, packet: bytes, nfft: int | None) -> int:
    if packet[6:12] != SOURCE_MAC:
        raise corrupt(path, pos, f"UDP port {PORT} packet not sent from the MAC address NEXMON")
    size = len(packet) - UDP_HEADERS - NEXMON_HEADER
    if size <= 0 or size % 4 or size > BUFFER or size // 4 not in BANDWIDTHS:
        raise corrupt(path, pos, f"CSI packet with {size} bytes of CSI (4 per value, 64/128/256 values)")
    if packet[UDP_HEADERS : UDP_HEADERS + 4] != b"\x11\x11\x11\x11":
        raise corrupt(path, pos + 16 + UDP_HEADERS, "CSI packet without the magic bytes 0x11111111")
    if nfft is not None and size // 4 != nfft:
        raise corrupt(path, pos, f"CSI packet with {size // 4} values after packets with {nfft}")
    return size // 4


def frames(seq: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]], int]:
    """Packet indices (T, P) of the time steps holding every (core, stream) pair once,
    ordered as ``pair_list``; and the number of steps skipped as incomplete."""
    pair_list = sorted({(int(c), int(s)) for c, s in pairs})
    code = {p: i for i, p in enumerate(pair_list)}
    starts = np.r_[0, np.flatnonzero(np.diff(seq) != 0) + 1, len(seq)]
    rows, skipped = [], 0
    for a, b in zip(starts[:-1], starts[1:]):
        slots = [code[(int(c), int(s))] for c, s in pairs[a:b]]
        if sorted(slots) != list(range(len(pair_list))):
            skipped += 1
            continue
        rows.append(a + np.argsort(slots))
    return np.array(rows, dtype=np.intp).reshape(-1, len(pair_list)), pair_list, skipped


def read_nexmon(path: Path, key: str | None = None, *, name: str = "nexmon") -> CsiCapture:
    """A nexmon_csi capture as (T, core/stream pairs, nfft) complex64 CSI with time stamps."""
    import csiread

    data = read_bytes(path)
    packets, nfft, offsets = scan(path, data)
    try:
        cap = csiread.Nexmon(str(path), chip=CHIPS[name], bw=BANDWIDTHS[nfft], if_report=False, bufsize=packets)
        cap.read()
    except Exception as exc:
        raise parser_failed(path, "Nexmon", exc) from None
    pairs = np.stack([np.asarray(cap.core), np.asarray(cap.spatial)], axis=1)
    rows, pair_list, skipped = frames(np.asarray(cap.seq), pairs)
    if not len(rows):
        raise corrupt(path, 24, f"no sequence number has a packet for each of {len(pair_list)} core/stream pairs")
    csi = np.asarray(cap.csi)
    if name in FLOAT_LAYOUTS:
        words = np.stack([np.frombuffer(data, PCAP_MAGIC[data[:4]][0] + "u4", nfft, o) for o in offsets])
        csi = csi * np.exp2(-autoscale_shift(words, *FLOAT_LAYOUTS[name]))[:, None]
    t = np.asarray(cap.sec).astype(np.float64) + np.asarray(cap.usec) * (1e-9 if cap.nano else 1e-6)
    return CsiCapture(
        csi=csi[rows].astype(np.complex64),
        source=path,
        format=name,
        timestamps_s=t[rows[:, 0]],
        axes=("time", "core/stream", "subcarrier"),
        antennas=tuple(f"core{c}-ss{s}" for c, s in pair_list),
        subcarriers=np.fft.fftfreq(nfft, 1.0 / nfft).astype(np.int64),
        info={
            "device": f"Broadcom bcm{CHIPS[name]} (nexmon_csi)",
            "bandwidth_mhz": BANDWIDTHS[nfft],
            "incomplete_steps_skipped": skipped,
        },
    )
