"""The NR link's per-packet numerics as one numba kernel (its plain-Python reference is in
``tests/test_nr_link.py``): effective SINR per MCS, link adaptation, segmentation and HARQ.

Arrays are one direction's slices of :class:`rfwm.link.nr.tables.LinkTables`.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def eesm_db_kernel(sinr, beta, lo_db, hi_db, out):
    """out[m] = EESM effective SINR [dB] of linear SINRs ``sinr (K,)`` with ``beta[m]``,
    clamped to [lo_db, hi_db] (evaluated around the smallest SINR: no underflow)."""
    k = sinr.shape[0]
    for m in range(beta.shape[0]):
        b = beta[m]
        x0 = np.inf
        for j in range(k):
            x0 = min(x0, sinr[j] / b)
        acc = 0.0
        for j in range(k):
            acc += np.exp(x0 - sinr[j] / b)
        eff = b * (x0 - np.log(acc / k))
        db = 10.0 * np.log10(eff) if eff > 0 else lo_db
        out[m] = min(max(db, lo_db), hi_db)


@nb.njit(cache=True, nogil=True)
def snr_index(db, snr_min, snr_step, n_snr):
    """Sionna's grid quantisation: clip(round((db - min) / step), 0, n - 1)."""
    i = np.rint((db - snr_min) / snr_step)
    return int(min(max(i, 0.0), n_snr - 1.0))


@nb.njit(cache=True, nogil=True)
def select_mcs(eff_db, offset_db, tbler, available, n_prb, target, snr_min, snr_step):
    """Highest available MCS whose TBLER at its effective SINR minus the OLLA offset on
    ``n_prb`` PRBs meets ``target``; the lowest available one if none does."""
    n_snr = tbler.shape[2]
    best = available[0]
    for a in range(available.shape[0]):
        m = available[a]
        if tbler[m, n_prb - 1, snr_index(eff_db[m] - offset_db, snr_min, snr_step, n_snr)] <= target:
            best = m
    return best


@nb.njit(cache=True, nogil=True)
def last_tb_prbs(tbs_m, bits):
    """(full-carrier TBs, PRBs of the last partial TB or 0) of a ``bits`` packet at one MCS
    (``tbs_m`` its TB sizes for 1..n_prb PRBs)."""
    full = tbs_m[tbs_m.shape[0] - 1]
    b = max(bits, 1)
    n_full = b // full
    rest = b - n_full * full
    return n_full, (np.searchsorted(tbs_m, rest) + 1 if rest > 0 else 0)


@nb.njit(cache=True, nogil=True)
def select_packet_mcs(eff_db, offset_db, tbler, tbs, available, bits, target, snr_min, snr_step):
    """Link adaptation for a whole packet: the highest available MCS at which every TB the
    packet needs (full-carrier ones and the last, smaller one, whose short code blocks fail
    more often) meets ``target`` at the MCS's effective SINR minus the OLLA offset; the lowest
    available MCS if none does."""
    n_snr, n_prb = tbler.shape[2], tbler.shape[1]
    best = available[0]
    for a in range(available.shape[0]):
        m = available[a]
        i = snr_index(eff_db[m] - offset_db, snr_min, snr_step, n_snr)
        n_full, n_last = last_tb_prbs(tbs[m], bits)
        ok = True
        if n_full > 0 and tbler[m, n_prb - 1, i] > target:
            ok = False
        if n_last > 0 and tbler[m, n_last - 1, i] > target:
            ok = False
        if ok:
            best = m
    return best


@nb.njit(cache=True, nogil=True)
def packet_kernel(
    sinr, beta, tbler, tbs, available, bits, offset_db, params, draws, eff_db
):  # pragma: no cover - compiled
    """One packet (see :mod:`rfwm.link.nr.link`). ``params`` float64: [target, delta_up,
    delta_down, max_tx, rtt_slots, max_slots, snr_min, snr_step, eff_lo_db, eff_hi_db].
    Returns (mcs, delivered, last_slot, n_tx, n_err, n_retx, prb_slots, first TBLER,
    new offset); ``eff_db`` (n_mcs,) is filled with the effective SINRs."""
    target, d_up, d_down = params[0], params[1], params[2]
    max_tx, rtt, max_slots = int(params[3]), int(params[4]), int(params[5])
    snr_min, snr_step = params[6], params[7]
    eesm_db_kernel(sinr, beta, params[8], params[9], eff_db)
    n_prb_full = tbs.shape[1]
    mcs = select_packet_mcs(eff_db, offset_db, tbler, tbs, available, bits, target, snr_min, snr_step)
    idx = snr_index(eff_db[mcs], snr_min, snr_step, tbler.shape[2])
    n_full, n_last = last_tb_prbs(tbs[mcs], bits)
    n_tb = n_full + (1 if n_last > 0 else 0)
    prbs = np.full(n_tb, n_prb_full, dtype=np.int64)
    if n_last > 0:
        prbs[n_tb - 1] = n_last
    tries = np.zeros(n_tb, dtype=np.int64)
    queue_tb = np.empty(n_tb * max_tx, dtype=np.int64)  # retransmissions, FIFO by ready slot
    queue_at = np.empty(n_tb * max_tx, dtype=np.int64)
    head = tail = 0
    next_new = done = slot = n_tx = n_err = n_retx = prb_slots = 0
    last = -1
    first_tbler = tbler[mcs, prbs[0] - 1, idx]
    offset = offset_db
    while done < n_tb:
        if head < tail and queue_at[head] <= slot:
            tb = queue_tb[head]
            head += 1
        elif next_new < n_tb:
            tb = next_new
            next_new += 1
        else:
            slot = queue_at[head]  # idle until the next retransmission is due
            continue
        if slot >= max_slots:
            return mcs, False, slot, n_tx, n_err, n_retx, prb_slots, first_tbler, offset
        if tries[tb] > 0:
            n_retx += 1
        ack = draws[n_tx] >= tbler[mcs, prbs[tb] - 1, idx]
        n_tx += 1
        prb_slots += prbs[tb]
        tries[tb] += 1
        offset = max(min(offset - d_down if ack else offset + d_up, 20.0), -20.0)
        if ack:
            done += 1
            last = slot
        else:
            n_err += 1
            if tries[tb] >= max_tx:
                return mcs, False, slot, n_tx, n_err, n_retx, prb_slots, first_tbler, offset
            queue_tb[tail] = tb
            queue_at[tail] = slot + rtt
            tail += 1
        slot += 1
    return mcs, True, last, n_tx, n_err, n_retx, prb_slots, first_tbler, offset
