"""The per-step 5G NR link: one packet over PUSCH (uplink) or PDSCH (downlink).

For one packet of ``bits`` on the serving AP's channel at one control step:

1. per-subcarrier SINR after MRC over the AP's antennas,
   ``sinr_k = p_eq * ||g_k||^2 / (k_B T B F L)`` (noise and link margin of
   :class:`rfwm.link.power.PowerConfig`; ``p_eq`` the power that gives the transmission's
   power spectral density over the whole band B);
2. effective SINR per MCS by EESM, ``-beta_m ln(mean_k exp(-sinr_k / beta_m))``, clamped as
   ``sionna.sys.EESM`` does;
3. MCS by link adaptation: the highest MCS at which every TB the packet needs (the
   full-carrier ones and the last, smaller one) meets the BLER target at the MCS's own
   effective SINR (the sounded channel) minus an outer-loop offset; for one allocation this is
   ``sionna.sys.InnerLoopLinkAdaptation`` on per-subcarrier SINRs. The offset follows ``sionna.sys.OuterLoopLinkAdaptation``'s
   rule: + ``delta_up`` after a NACK, - ``delta_up * target / (1 - target)`` after an ACK,
   within [-20, 20] dB;
4. the packet split into transport blocks of the carrier's PRBs (the last one on the fewest
   PRBs that hold the rest, at the same power spectral density), one TB per slot;
5. each TB decoded with probability 1 - TBLER from Sionna's tables; a failed TB is
   retransmitted (HARQ, no soft combining) ``harq_rtt_slots`` later, at most ``harq_max_tx``
   times, retransmissions first;
6. the packet is delivered when its last TB is decoded within the deadline (35 ms); a TB that
   exhausts HARQ, or a deadline passed, loses it. Energy: power x allocated share x slot time
   of every transmission made.

All lookups come from :func:`rfwm.link.nr.tables.link_tables`, so a step makes no torch call.

Example::

    link = NRLink(PowerConfig(), bandwidth_hz=20e6, n_antennas=8)
    link.reset(seed=0)
    tx = link.uplink(gains, power_w=0.1, bits=4096)      # gains: MRC gains (K,)
    tx.delivered, tx.latency_s, tx.mcs, tx.retx
"""

from __future__ import annotations

import math

import numpy as np

from rfwm.link.handover import HandoverConfig
from rfwm.link.model import Transmission
from rfwm.link.nr._kernels import eesm_db_kernel, packet_kernel
from rfwm.link.nr.config import NRLinkConfig
from rfwm.link.nr.tables import link_tables
from rfwm.link.power import PowerConfig

UPLINK, DOWNLINK = 0, 1  # Sionna SYS MCS categories: 0 PUSCH, 1 PDSCH


def eesm_db(sinr: np.ndarray, beta: np.ndarray, lo_db: float, hi_db: float) -> np.ndarray:
    """Effective SINR [dB] per MCS: linear SINRs ``(K,)`` and EESM betas ``(n_mcs,)`` ->
    ``(n_mcs,)``, clamped to ``[lo_db, hi_db]`` as ``sionna.sys.EESM`` clamps."""
    out = np.empty(np.asarray(beta).shape[0])
    eesm_db_kernel(np.ascontiguousarray(sinr, dtype=np.float64), np.asarray(beta, dtype=np.float64), lo_db, hi_db, out)
    return out


def open_loop_power_w(pathloss: float, n_prb: int, cfg: NRLinkConfig, p_max_w: float) -> float:
    """TS 38.213 Sec. 7.1.1 open-loop PUSCH power as in ``sionna.sys.open_loop_uplink_power_control``:
    ``min(P0 + alpha 10 log10(PL) + 10 log10(#PRB), P_max)`` dBm, returned in W."""
    p_dbm = cfg.p0_dbm + cfg.alpha * 10.0 * math.log10(pathloss) + 10.0 * math.log10(n_prb)
    p_dbm = min(p_dbm, 10.0 * math.log10(p_max_w * 1e3))
    return 10 ** (p_dbm / 10) * 1e-3


class NRLink:
    """The NR link of the closed loop, both directions (see the module docstring).

    ``power``: noise, link margin and p_max of :mod:`rfwm.link.power`; ``bandwidth_hz`` the
    carrier's (the CSI's band); ``n_antennas`` the serving AP's (for the open-loop pathloss).
    """

    name = "nr"

    def __init__(
        self,
        power: PowerConfig = PowerConfig(),
        bandwidth_hz: float = 20e6,
        n_antennas: int = 8,
        config: NRLinkConfig = NRLinkConfig(),
        handover: HandoverConfig = HandoverConfig(),
    ):
        self.cfg = config.validate()
        self.handover = handover.validate()
        self.power, self.bandwidth_hz, self.n_antennas = power, float(bandwidth_hz), int(n_antennas)
        self.n_prb = self.cfg.n_prb(bandwidth_hz)
        self.deadline_s = self.cfg.deadline_s
        self.tables = link_tables(self.n_prb, self.cfg.re_per_prb, self.cfg.mcs_table)
        self.prb_hz = 12 * self.cfg.scs_khz * 1e3
        self.max_slots = int(math.floor(self.cfg.deadline_s / self.cfg.slot_s + 1e-9))
        self._per_watt = 1.0 / (power.noise_power_w * 10 ** (power.link_margin_db / 10))
        t = self.tables
        self._tbler = (np.ascontiguousarray(t.tbler[UPLINK]), np.ascontiguousarray(t.tbler[DOWNLINK]))
        self._tbs = (np.ascontiguousarray(t.tbs[UPLINK]), np.ascontiguousarray(t.tbs[DOWNLINK]))
        self._available = (np.flatnonzero(t.available(UPLINK)), np.flatnonzero(t.available(DOWNLINK)))
        self._min_tbs = tuple(int(self._tbs[c][self._available[c][0], -1]) for c in (UPLINK, DOWNLINK))
        delta_down = self.cfg.olla_delta_up_db * self.cfg.bler_target / (1.0 - self.cfg.bler_target)
        self._params = np.array(
            [
                self.cfg.bler_target,
                self.cfg.olla_delta_up_db,
                delta_down,
                self.cfg.harq_max_tx,
                self.cfg.harq_rtt_slots,
                self.max_slots,
                t.snr_min_db,
                t.snr_step_db,
                t.sinr_eff_min_db,
                t.sinr_eff_max_db,
            ]
        )
        self._eff_db = np.empty(t.n_mcs)
        self.offset_db = [0.0, 0.0]  # OLLA offsets [dB], uplink and downlink
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        """Fresh link-adaptation state and HARQ draws for one run."""
        self.rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x4E52])
        self.offset_db = [0.0, 0.0]

    def config(self) -> dict:
        return {"model": self.name, "n_prb": self.n_prb, **self.cfg.to_dict(), "handover": self.handover.to_dict()}

    # -- the two directions -----------------------------------------------------------------
    def uplink(self, gains: np.ndarray, power_w: float, bits: int) -> Transmission:
        """One uplink packet at the target power ``power_w`` [W] (over the whole band), or at
        the open-loop power when configured; ``gains`` the serving AP's MRC gains ``(K,)``."""
        if self.cfg.power_control == "open-loop":
            pathloss = self.n_antennas / max(float(np.mean(gains)), 1e-300)
            p_alloc = open_loop_power_w(pathloss, self.n_prb, self.cfg, self.power.p_max_w)
            p_band = p_alloc * self.bandwidth_hz / (self.n_prb * self.prb_hz)
        else:
            p_band = float(power_w)
        return self._packet(UPLINK, gains, p_band, bits)

    def downlink(self, gains: np.ndarray, bits: int) -> Transmission:
        """One downlink packet from the serving AP at ``downlink_power_w`` over the band."""
        return self._packet(DOWNLINK, gains, self.cfg.downlink_power_w, bits)

    # -- one packet ---------------------------------------------------------------------------
    def _packet(self, category: int, gains: np.ndarray, p_band: float, bits: int) -> Transmission:
        sinr = (p_band * self._per_watt) * np.asarray(gains, dtype=np.float64)
        draws = self.rng.random(self._max_draws(bits, category))
        mcs, ok, last, n_tx, n_err, n_retx, prb_slots, bler0, offset = packet_kernel(
            sinr,
            self.tables.beta,
            self._tbler[category],
            self._tbs[category],
            self._available[category],
            int(bits),
            self.offset_db[category],
            self._params,
            draws,
            self._eff_db,
        )
        self.offset_db[category] = offset
        latency = (last + 1) * self.cfg.slot_s if ok else math.inf
        return Transmission(
            power_w=p_band,
            rate_bps=bits / latency if ok else 0.0,
            latency_s=latency,
            energy_j=p_band * prb_slots * self.prb_hz / self.bandwidth_hz * self.cfg.slot_s,
            delivered=bool(ok),
            mcs=int(mcs),
            tb_tx=int(n_tx),
            tb_errors=int(n_err),
            retx=int(n_retx),
            bler=float(bler0),
            sinr_eff_db=float(self._eff_db[mcs]),
        )

    def _max_draws(self, bits: int, category: int) -> int:
        """Uniform draws one packet can need: TBs at the lowest MCS x HARQ transmissions, at most
        one per slot before the deadline."""
        return min(self.max_slots, -(-max(int(bits), 1) // self._min_tbs[category]) * self.cfg.harq_max_tx) + 1
