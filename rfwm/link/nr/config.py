"""Every constant of the 5G NR link layer, with its source: :class:`NRLinkConfig`.

Example::

    cfg = NRLinkConfig().validate()
    cfg.n_prb(20e6), cfg.slot_s          # (51, 0.0005): 20 MHz at 30 kHz SCS
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from rfwm.infra.errors import InputError
from rfwm.link.model import LinkConfig

#: Maximum transmission bandwidth N_RB per (SCS [kHz], channel bandwidth [MHz]), FR1,
#: TS 38.101-1 Table 5.3.2-1.
N_RB_FR1 = {
    15: {5: 25, 10: 52, 15: 79, 20: 106, 25: 133, 30: 160, 40: 216, 50: 270},
    30: {5: 11, 10: 24, 15: 38, 20: 51, 25: 65, 30: 78, 40: 106, 50: 133, 60: 162, 80: 217, 100: 273},
    60: {10: 11, 15: 18, 20: 24, 25: 31, 30: 38, 40: 51, 50: 65, 60: 79, 80: 107, 100: 135},
}
#: MCS tables of TS 38.214 with BLER tables in Sionna SYS: 1 = Table 5.1.3.1-1 (up to 64-QAM),
#: 2 = Table 5.1.3.1-2 (up to 256-QAM)
MCS_TABLES = (1, 2)
POWER_CONTROL = ("target", "open-loop")


@dataclass(frozen=True)
class NRLinkConfig:
    """The NR link layer's settings (uplink PUSCH, downlink PDSCH, one robot, FDD).

    Numerology and resources
      * ``scs_khz``: subcarrier spacing, TS 38.211 Sec. 4.2 (mu = log2(scs / 15)); a slot of
        14 OFDM symbols lasts 1 ms / 2^mu (0.5 ms at 30 kHz).
      * the carrier's PRBs follow from the radio's bandwidth and the SCS
        (:data:`N_RB_FR1`, TS 38.101-1 Table 5.3.2-1): 51 PRBs for 20 MHz at 30 kHz.
      * ``dmrs_symbols``: one front-loaded DMRS symbol per slot (TS 38.211 Sec. 6.4.1.1.3):
        12 x 13 = 156 data REs per PRB, the cap of TS 38.214 Sec. 5.1.3.2.
    Modulation and coding
      * ``mcs_table``: TS 38.214 Table 5.1.3.1-1 (1) or -2 (2); transport-block sizes by
        TS 38.214 Sec. 5.1.3.2 / 6.1.4.2 (``sionna.phy.nr``), BLER from Sionna SYS's PUSCH /
        PDSCH tables, effective SINR by EESM with Sionna's beta table.
      * ``bler_target``: link adaptation's target TB error rate; 0.1 is the BLER of the CQI
        definition, TS 38.214 Sec. 5.2.2.1.
      * ``olla_delta_up_db``: outer-loop step after a NACK (Sionna SYS
        ``OuterLoopLinkAdaptation`` default; the step after an ACK follows from the target).
    HARQ
      * ``harq_max_tx``: transmissions of one TB (the first + 3 retransmissions, the usual
        NR configuration); a TB still in error after them loses its packet.
      * ``harq_rtt_slots``: slots from a failed transmission to its retransmission (PUSCH
        decoding, the NACK / new grant and the UE's preparation, TS 38.214 Sec. 6.4 N2 of a
        few symbols plus K2 >= 1 slot: 4 slots, 2 ms at 30 kHz).
    Power
      * ``power_control``: ``target`` (default) transmits the uplink at rfwm's target power p_t
        (:mod:`rfwm.link.power`), the power every controller uses; ``open-loop`` uses the
        3GPP open-loop rule of TS 38.213 Sec. 7.1.1 as Sionna SYS implements it,
        P = min(P0 + alpha PL + 10 log10(#PRB), P_max) [dBm] with full pathloss compensation
        (``alpha`` = 1, Sionna SYS's default), P_max the target rule's ``p_max_w`` and
        ``p0_dbm`` = -57 dBm per PRB: the noise per PRB of :class:`rfwm.link.power.PowerConfig`
        (-174 dBm/Hz + 10 log10(360 kHz) + 9 dB noise figure + 32 dB link margin = -77.4 dBm)
        plus 20 dB. (Sionna SYS's default of -90 dBm assumes no link margin: here it would leave
        every packet at an SINR of about -13 dB.)
      * the downlink is sent at the AP's ``downlink_power_w`` over the reciprocal channel
        with the AP's 8-antenna MRT gain.
    A packet not decoded within ``deadline_s`` (the 35 ms control step) is lost.
    """

    scs_khz: int = 30
    dmrs_symbols: int = 1
    mcs_table: int = 1
    bler_target: float = 0.1
    olla_delta_up_db: float = 1.0
    harq_max_tx: int = 4
    harq_rtt_slots: int = 4
    power_control: str = "target"
    p0_dbm: float = -57.0
    alpha: float = 1.0
    downlink_power_w: float = LinkConfig.downlink_power_w
    deadline_s: float = LinkConfig.deadline_s

    symbols_per_slot = 14  # normal cyclic prefix, TS 38.211 Sec. 4.3.2

    def validate(self) -> "NRLinkConfig":
        if self.scs_khz not in N_RB_FR1:
            raise InputError(f"--scs: expected one of {sorted(N_RB_FR1)} kHz, got {self.scs_khz}")
        if not (isinstance(self.bler_target, (int, float)) and 0.0 < self.bler_target < 1.0):
            raise InputError(f"--bler-target: expected a value in (0, 1), got {self.bler_target}")
        if self.mcs_table not in MCS_TABLES:
            raise InputError(f"--mcs-table: expected one of {MCS_TABLES}, got {self.mcs_table}")
        if self.power_control not in POWER_CONTROL:
            raise InputError(f"--power-control: expected one of {POWER_CONTROL}, got {self.power_control!r}")
        if not 1 <= self.dmrs_symbols <= 4:
            raise InputError(f"DMRS symbols: expected 1-4, got {self.dmrs_symbols}")
        if not 1 <= self.harq_max_tx <= 16 or not 1 <= self.harq_rtt_slots <= 64:
            raise InputError(
                f"HARQ: expected 1-16 transmissions and 1-64 slots RTT, got {self.harq_max_tx}, {self.harq_rtt_slots}"
            )
        if not (math.isfinite(self.olla_delta_up_db) and self.olla_delta_up_db > 0):
            raise InputError(f"OLLA step: expected a positive dB value, got {self.olla_delta_up_db}")
        if not (0.0 <= self.alpha <= 1.0 and math.isfinite(self.p0_dbm)):
            raise InputError(f"open-loop power control: expected alpha in [0, 1], got {self.alpha}")
        if not (self.downlink_power_w > 0 and math.isfinite(self.downlink_power_w)):
            raise InputError(f"downlink power: expected > 0 W, got {self.downlink_power_w}")
        if not (self.deadline_s > 0 and math.isfinite(self.deadline_s)):
            raise InputError(f"deadline: expected > 0 s, got {self.deadline_s}")
        return self

    @property
    def slot_s(self) -> float:
        """Slot duration [s]: 1 ms / 2^mu."""
        return 1e-3 * 15.0 / self.scs_khz

    def n_prb(self, bandwidth_hz: float) -> int:
        """PRBs of a carrier of ``bandwidth_hz`` at this SCS (TS 38.101-1 Table 5.3.2-1)."""
        mhz = bandwidth_hz / 1e6
        table = N_RB_FR1[self.scs_khz]
        key = int(round(mhz))
        if abs(mhz - key) > 1e-6 or key not in table:
            raise InputError(
                f"NR carrier: expected a bandwidth of {sorted(table)} MHz at {self.scs_khz} kHz SCS, got {mhz:g} MHz"
            )
        return table[key]

    @property
    def re_per_prb(self) -> int:
        """Data resource elements per PRB and slot (12 subcarriers x data symbols, at most 156)."""
        return min(156, 12 * (self.symbols_per_slot - self.dmrs_symbols))

    def to_dict(self) -> dict:
        return asdict(self)
