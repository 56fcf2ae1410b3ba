"""The atomic flags and C-JEPA's background imagination (bit-identical to the foreground)."""

import threading
import time

import numpy as np
import pytest
import torch
from numba import njit

import rfwm.cjepa.imagination_worker as W
from rfwm.cjepa.agent import CJEPAAgent
from rfwm.cjepa.fast_step import FastRSSM
from rfwm.cjepa.networks import CJEPA, CJEPAConfig
from rfwm.infra.atomics import compare_exchange, exchange, load, py_exchange, py_load, py_store, spin_until, store

CFG = CJEPAConfig(depth=4, embed=32, deter=24, hidden=24, groups=4, classes=4)


def _model(seed):
    torch.manual_seed(seed)
    m = CJEPA(CFG).eval()
    with torch.no_grad():
        for p in m.parameters():
            p.mul_(1.5)
    return m


@njit(nogil=True)
def _ops(flags):
    store(flags, 0, 7)
    a = load(flags, 0)
    b = exchange(flags, 0, 9)
    c = compare_exchange(flags, 0, 5, 11)  # fails: 9 != 5
    d = compare_exchange(flags, 0, 9, 13)  # succeeds
    return a, b, c, d, load(flags, 0)


@njit(nogil=True)
def _increment(flags, n):
    for _ in range(n):
        while True:
            old = load(flags, 0)
            if compare_exchange(flags, 0, old, old + 1) == old:
                break


def test_atomic_operations():
    f = np.zeros(4, dtype=np.int64)
    assert _ops(f) == (7, 7, 9, 9, 13)
    py_store(f, 2, -3)
    assert py_load(f, 2) == -3 and py_exchange(f, 2, 4) == -3 and f[2] == 4
    t = time.perf_counter()
    assert spin_until(f, 1, 1, 1000) is False  # times out after its polls
    assert time.perf_counter() - t < 1.0
    f[1] = 1
    assert spin_until(f, 1, 1, 1000) is True
    with pytest.raises(Exception):
        py_load(np.zeros(4, dtype=np.int32), 0)  # int64 flags only


def test_compare_exchange_is_atomic_across_threads():
    f = np.zeros(1, dtype=np.int64)
    _increment(f, 10)
    f[0] = 0
    threads = [threading.Thread(target=_increment, args=(f, 200_000)) for _ in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert f[0] == 400_000


def test_worker_equals_imagine_raw(rng):
    fast = FastRSSM(_model(1))
    worker = W.ImaginationWorker(fast, 7)
    try:
        for trial in range(40):
            h = rng.standard_normal(CFG.deter).astype(np.float32)
            z = rng.integers(-1 if trial % 5 == 0 else 0, CFG.classes, CFG.groups).astype(np.int64)
            a = int(rng.integers(-1, CFG.actions))
            steps = int(rng.integers(1, 8))
            worker.start(h, z, a, steps)
            h_in, z_in = h.copy(), z.copy()
            h[:] = 0  # inputs were copied at start
            z[:] = 0
            got = worker.result()
            want = fast.imagine_raw(h_in, z_in, a, steps)
            for g, w in zip(got, want):
                assert g.dtype == w.dtype and g.shape == w.shape
                np.testing.assert_array_equal(g, w)
    finally:
        worker.close()


def test_worker_misuse_and_close(rng):
    fast = FastRSSM(_model(2))
    worker = W.ImaginationWorker(fast, 3)
    h = rng.standard_normal(CFG.deter).astype(np.float32)
    z = np.zeros(CFG.groups, dtype=np.int64)
    with pytest.raises(RuntimeError, match="no background imagination"):
        worker.result()
    for steps in (0, 4):
        with pytest.raises(ValueError, match="steps must be in 1..3"):
            worker.start(h, z, 0, steps)
    worker.start(h, z, 0, 3)
    with pytest.raises(RuntimeError, match="pending"):
        worker.start(h, z, 0, 3)
    worker.close()  # waits for the pending job
    assert not worker._thread.is_alive()
    worker.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        worker.start(h, z, 0, 1)
    with pytest.raises(ValueError, match="max_steps"):
        W.ImaginationWorker(fast, 0)


def test_idle_worker_parks_and_wakes(rng, monkeypatch):
    monkeypatch.setattr(W, "_IDLE_POLLS", 50)
    fast = FastRSSM(_model(3))
    worker = W.ImaginationWorker(fast, 4)
    try:
        h = rng.standard_normal(CFG.deter).astype(np.float32)
        z = rng.integers(0, CFG.classes, CFG.groups).astype(np.int64)
        for _ in range(3):
            deadline = time.time() + 5
            while py_load(worker._flags, W.CMD) != W.SLEEP and time.time() < deadline:
                time.sleep(0.01)
            assert py_load(worker._flags, W.CMD) == W.SLEEP  # parked on its semaphore
            worker.start(h, z, 2, 4)
            for g, w in zip(worker.result(), fast.imagine_raw(h, z, 2, 4)):
                np.testing.assert_array_equal(g, w)
        deadline = time.time() + 5
        while py_load(worker._flags, W.CMD) != W.SLEEP and time.time() < deadline:
            time.sleep(0.01)
    finally:
        worker.close()  # wakes a parked worker to stop it
    assert not worker._thread.is_alive()


def test_prefetched_imagination_is_bit_identical(rng):
    """An agent that prefetches after every executed action (the closed loop's overlap)
    agrees bit for bit with one that does not, through observations, skips, actions the
    robot replaced, prefetches that do not match the next rollout (dropped), and a reset
    with a prefetch pending."""
    m = _model(5)
    plain, pre = CJEPAAgent(m), CJEPAAgent(m)
    obs = rng.integers(0, 256, (60, 64, 64, 3), dtype=np.uint8)
    calls = []
    imagine_raw = pre.fast.imagine_raw
    pre.fast.imagine_raw = lambda *a: calls.append(a[-1]) or imagine_raw(*a)
    try:
        for t in range(60):
            outs = []
            for ag in (plain, pre):
                hs, zs, ent = ag.imagine_ahead(6)
                if t % 3 == 0:
                    ag.observe(obs[t])
                else:
                    ag.imagine_step()
                a = ag.act()
                if t % 7 == 3:
                    a = (a + 1) % CFG.actions
                ag.set_prev_action(a)
                if ag is pre:
                    ag.prefetch_imagination(5 if t % 11 == 5 else 6)  # 5: never taken, dropped
                    if t == 30:
                        ag.prefetch_imagination(6)  # replaces a pending one
                outs.append((hs, zs, ent, a, ag.h.numpy().copy(), ag.z.numpy().copy(), ag.surprise))
            for x, y in zip(*outs):
                np.testing.assert_array_equal(x, y)
        assert len(calls) < 15  # the worker computed the rest
        pre.prefetch_imagination(6)
        pre.reset()  # drops the pending result
        plain.reset()
        for ag in (plain, pre):
            ag.observe(obs[0])
        np.testing.assert_array_equal(plain.imagine_ahead(6)[0], pre.imagine_ahead(6)[0])
    finally:
        pre.close_background()
    assert pre._worker is None


def test_dropped_worker_stops_its_thread(rng):
    import gc

    worker = W.ImaginationWorker(FastRSSM(_model(4)), 2)
    thread = worker._thread
    worker.start(rng.standard_normal(CFG.deter).astype(np.float32), np.zeros(CFG.groups, dtype=np.int64), 1, 2)
    worker.result()
    del worker
    gc.collect()
    thread.join(timeout=10)
    assert not thread.is_alive()
