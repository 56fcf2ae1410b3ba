"""The NR link layer against Sionna SYS / PHY (the oracles) and its per-packet kernel against a
plain-Python reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rfwm.infra.errors import InputError
from rfwm.link.handover import HandoverConfig
from rfwm.link.nr import NRLink, NRLinkConfig, eesm_db, link_tables, open_loop_power_w
from rfwm.link.nr._kernels import packet_kernel, select_mcs
from rfwm.link.power import PowerConfig

N_PRB, RE = 51, 156


@pytest.fixture(scope="module")
def tables():
    return link_tables(N_PRB, RE, 1)


@pytest.fixture(scope="module")
def phy():
    from sionna.sys import PHYAbstraction

    return PHYAbstraction()


def _gains_for_snr(snr_db, k=16, seed=0):
    """MRC gains whose per-subcarrier SNR at 1 W is ``snr_db`` on average (Rayleigh over k)."""
    pc = PowerConfig()
    rng = np.random.default_rng(seed)
    fade = np.abs(rng.normal(size=k) + 1j * rng.normal(size=k)) ** 2 / 2
    return fade * 10 ** (snr_db / 10) * pc.noise_power_w * 10 ** (pc.link_margin_db / 10)


def test_tbs_and_tbler_equal_sionna_at_table_points(tables, phy):
    mcs = torch.tensor([3, 9, 14, 20, 27], dtype=torch.int32)
    n_prb = torch.tensor([1, 5, 17, 40, 51], dtype=torch.int32)
    snr_db = torch.tensor([-2.0, 4.3, 9.9, 15.1, 21.7])
    for category in (0, 1):
        bits, _, _, tbler, _ = phy(
            mcs, sinr_eff=10 ** (snr_db / 10), num_allocated_re=n_prb * RE, mcs_table_index=1, mcs_category=category
        )
        idx = tables.snr_index(snr_db.numpy())
        ours = tables.tbler[category, mcs.numpy(), n_prb.numpy() - 1, idx]
        np.testing.assert_allclose(ours, tbler.numpy(), rtol=1e-6, atol=1e-7)
        delivered = bits.numpy()[bits.numpy() > 0]  # TB size of the ACKed transmissions
        expect = tables.tbs[category, mcs.numpy(), n_prb.numpy() - 1][bits.numpy() > 0]
        np.testing.assert_array_equal(delivered, expect)


def test_eesm_equals_sionna(tables):
    from sionna.sys import EESM

    rng = np.random.default_rng(3)
    sinr = 10 ** (rng.uniform(-5, 25, size=16) / 10)
    ours = eesm_db(sinr, tables.beta, tables.sinr_eff_min_db, tables.sinr_eff_max_db)
    s = torch.tensor(sinr, dtype=torch.float32).reshape(1, 16, 1, 1).expand(29, 1, 16, 1, 1)
    theirs = EESM()(s, torch.arange(29, dtype=torch.int32).reshape(29, 1), mcs_table_index=1)
    np.testing.assert_allclose(ours, 10 * np.log10(theirs.numpy().ravel()), atol=1e-3)


def test_mcs_selection_equals_sionna_illa(tables, phy):
    """One allocation (a packet of full-carrier TBs): the MCS equals Sionna's inner loop."""
    from sionna.sys import InnerLoopLinkAdaptation

    illa = InnerLoopLinkAdaptation(phy, bler_target=0.1)
    link = NRLink(PowerConfig(), 20e6, 8)
    for snr_db in (0.0, 6.0, 12.0, 18.0, 26.0):
        for seed in range(3):
            g = _gains_for_snr(snr_db, k=12, seed=seed)
            sinr = link._per_watt * g
            eff = eesm_db(sinr, tables.beta, tables.sinr_eff_min_db, tables.sinr_eff_max_db)
            ours = select_mcs(
                eff, 0.0, link._tbler[0], link._available[0], N_PRB, 0.1, tables.snr_min_db, tables.snr_step_db
            )
            # the same SINRs (at 1 W) on every RE of the carrier: 13 data symbols x 612 subcarriers,
            # each of the 12 values on 51 of them, so both sides average with equal weights
            grid = torch.tensor(np.repeat(sinr, N_PRB), dtype=torch.float32).reshape(1, -1, 1, 1).expand(13, -1, 1, 1)
            theirs = int(illa(sinr=grid, mcs_table_index=1, mcs_category=0))
            assert ours == theirs, (snr_db, seed)
            link.reset(0)
            tb_size = int(tables.tbs[0, theirs, -1])
            assert link.uplink(g, 1.0, 2 * tb_size).mcs == theirs  # two full TBs: the same choice


def test_small_packets_get_an_mcs_their_short_blocks_can_carry(tables):
    """A latent or an action fills a few PRBs: its short code blocks need more SINR, so the MCS
    is chosen for that allocation, and the first transmission meets the target."""
    link = NRLink(PowerConfig(), 20e6, 8)
    for snr_db in (2.0, 8.0, 14.0, 20.0):
        g = _gains_for_snr(snr_db, seed=2)
        for bits in (64, 4096):
            link.reset(0)
            tx = link.uplink(g, 1.0, bits)
            assert tx.bler <= 0.1 or tx.mcs == int(np.flatnonzero(tables.available(0))[0]), (snr_db, bits, tx)


def test_open_loop_power_equals_sionna():
    from sionna.sys import open_loop_uplink_power_control

    cfg = NRLinkConfig(power_control="open-loop")
    for pl_db in (60.0, 90.0, 120.0, 150.0):
        theirs = open_loop_uplink_power_control(
            torch.tensor([10 ** (pl_db / 10)]), torch.tensor([12 * N_PRB]), alpha=cfg.alpha, p0_dbm=cfg.p0_dbm,
            ut_max_power_dbm=30.0,
        )  # fmt: skip
        assert open_loop_power_w(10 ** (pl_db / 10), N_PRB, cfg, 1.0) == pytest.approx(float(theirs), rel=1e-5)


def test_outer_loop_offset_follows_sionna_olla(phy):
    from sionna.sys import OuterLoopLinkAdaptation

    olla = OuterLoopLinkAdaptation(phy, num_ut=1, bler_target=0.1)
    link = NRLink(PowerConfig(), 20e6, 8)
    link.reset(0)
    g = _gains_for_snr(9.0, seed=1)  # a channel on which TBs fail now and then
    for _ in range(40):
        tx = link.uplink(g, 1.0, 4096)
        for k in range(tx.tb_tx):  # the same HARQ feedback, one TB transmission at a time
            ack = k == tx.tb_tx - 1 and tx.delivered
            olla(torch.tensor([RE * N_PRB]), harq_feedback=torch.tensor([int(ack or k >= tx.tb_errors)]))
    assert link.offset_db[0] == pytest.approx(float(olla.offset), abs=1e-4)


def _reference_packet(sinr, t, category, bits, offset, cfg, draws, max_slots):
    """Plain-Python reference of ``packet_kernel``."""
    eff = eesm_db(sinr, t.beta, t.sinr_eff_min_db, t.sinr_eff_max_db)
    avail = np.flatnonzero(t.available(category))

    def allocation(m):
        tbs = t.tbs[category, m]
        n_full, rest = divmod(bits, int(tbs[-1]))
        return [N_PRB] * n_full + ([int(np.argmax(tbs >= rest)) + 1] if rest else [])

    def meets(m):
        i = t.snr_index(eff[m] - offset)
        return all(t.tbler[category, m, n - 1, i] <= cfg.bler_target for n in set(allocation(m)))

    ok_mcs = [m for m in avail if meets(m)]
    mcs = int(ok_mcs[-1]) if ok_mcs else int(avail[0])
    prbs = allocation(mcs)
    tbler = [float(t.tbler[category, mcs, n - 1, t.snr_index(eff[mcs])]) for n in prbs]
    d_down = cfg.olla_delta_up_db * cfg.bler_target / (1 - cfg.bler_target)
    pending, retx, tries, slot, n_tx, done, last = list(range(len(prbs))), [], [0] * len(prbs), 0, 0, 0, -1
    while done < len(prbs):
        if retx and retx[0][0] <= slot:
            tb = retx.pop(0)[1]
        elif pending:
            tb = pending.pop(0)
        else:
            slot = retx[0][0]
            continue
        if slot >= max_slots:
            return mcs, False, offset
        ack = draws[n_tx] >= tbler[tb]
        n_tx += 1
        tries[tb] += 1
        offset = min(max(offset - d_down if ack else offset + cfg.olla_delta_up_db, -20.0), 20.0)
        if ack:
            done, last = done + 1, slot
        elif tries[tb] >= cfg.harq_max_tx:
            return mcs, False, offset
        else:
            retx.append((slot + cfg.harq_rtt_slots, tb))
        slot += 1
    return mcs, (last + 1) * cfg.slot_s, offset


def test_packet_kernel_matches_reference(tables):
    cfg = NRLinkConfig()
    link = NRLink(PowerConfig(), 20e6, 8)
    rng = np.random.default_rng(7)
    for trial in range(60):
        sinr = 10 ** (rng.uniform(-8, 28) / 10) * rng.exponential(size=16)
        bits = int(rng.choice([64, 4096, 98_304, 401_408]))
        category, offset = int(rng.integers(2)), float(rng.uniform(-3, 3))
        draws = rng.random(400)
        eff = np.empty(29)
        mcs, ok, last, *_, new_offset = packet_kernel(
            sinr, tables.beta, link._tbler[category], link._tbs[category], link._available[category], bits,
            offset, link._params, draws, eff,
        )  # fmt: skip
        ref_mcs, ref_latency, ref_offset = _reference_packet(
            sinr, tables, category, bits, offset, cfg, draws, link.max_slots
        )
        assert mcs == ref_mcs and new_offset == pytest.approx(ref_offset)
        assert ok == (ref_latency is not False)
        if ok:
            assert (last + 1) * cfg.slot_s == pytest.approx(ref_latency)


def test_cell_edge_gets_lower_mcs_and_more_slots():
    link = NRLink(PowerConfig(), 20e6, 8)
    link.reset(0)
    centre = link.uplink(_gains_for_snr(25.0), 1.0, 98_304)
    link.reset(0)
    edge = link.uplink(_gains_for_snr(3.0), 1.0, 98_304)
    assert edge.mcs < centre.mcs and edge.tb_tx > centre.tb_tx
    assert edge.latency_s > centre.latency_s and edge.delivered and centre.delivered


def _flat_gains(snr_db, k=16):
    pc = PowerConfig()
    return np.full(k, 10 ** (snr_db / 10) * pc.noise_power_w * 10 ** (pc.link_margin_db / 10))


def _delivered(link, gains, bits, seeds=range(20)):
    out = []
    for seed in seeds:
        link.reset(seed)
        out.append(link.uplink(gains, 1.0, bits))
    return out


def test_image_misses_the_deadline_where_a_latent_does_not():
    link = NRLink(PowerConfig(), 20e6, 8)
    g = _flat_gains(-3.0)  # near the lowest MCS's threshold: TBs fail often, HARQ retransmits
    latents, frames = _delivered(link, g, 4096), _delivered(link, g, 98_304)
    assert all(tx.delivered and tx.latency_s <= 0.035 for tx in latents)
    assert sum(not tx.delivered for tx in frames) >= 10  # 26 TBs: most frames run out of time or HARQ
    assert all(math.isinf(tx.latency_s) for tx in frames if not tx.delivered)
    tokens = _delivered(link, _flat_gains(-2.0), 401_408)  # ViT tokens need more slots than 35 ms holds
    assert not any(tx.delivered for tx in tokens)
    assert all(tx.delivered for tx in _delivered(link, _flat_gains(-2.0), 4096))


def test_draws_are_reproducible_per_seed():
    link = NRLink(PowerConfig(), 20e6, 8)
    g = _gains_for_snr(8.0, seed=4)
    runs = []
    for seed in (5, 5, 6):
        link.reset(seed)
        runs.append([(tx.delivered, tx.tb_tx) for tx in (link.uplink(g, 1.0, 98_304) for _ in range(30))])
    assert runs[0] == runs[1] and runs[0] != runs[2]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"scs_khz": -30}, "--scs"),
        ({"bler_target": 0.0}, "--bler-target"),
        ({"bler_target": 1.5}, "--bler-target"),
        ({"mcs_table": 7}, "--mcs-table"),
        ({"power_control": "closed"}, "--power-control"),
    ],
)
def test_bad_link_settings_are_refused(kwargs, match):
    with pytest.raises(InputError, match=match):
        NRLinkConfig(**kwargs).validate()


def test_handover_config_steps_and_sources():
    h = HandoverConfig()
    assert h.interruption_steps == 2 and h.ttt_steps == 3
    with pytest.raises(InputError, match="time-to-trigger"):
        HandoverConfig(time_to_trigger_ms=99).validate()
