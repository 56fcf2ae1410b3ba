"""C-JEPA's imagination on a second thread: the controller's next forecast, computed
while the caller does other work (in the closed loop: while the robot's physics step runs,
as the robot and the remote controller would on their two machines).

The worker thread lives inside one numba kernel (:func:`_serve`) that holds no GIL: it
polls an atomic command flag, runs :func:`rfwm.cjepa.fast_step._imagine` on its own input
and output buffers and publishes the job's sequence number when done. Handing a job over
costs a few microseconds; a ``threading`` primitive would cost ~50 us per wake-up on this
project's VM. After ~20 ms without work the worker parks on a semaphore (no CPU), and the
next job wakes it.

The result is bit-identical to :meth:`FastRSSM.imagine_raw` on the same inputs (the same
kernel on the same float32 data; no thread shares the computation).
"""

from __future__ import annotations

import threading
import weakref

import numpy as np
from numba import njit

from rfwm.cjepa.fast_step import FastRSSM, _imagine
from rfwm.infra.atomics import compare_exchange, cpu_yield, load, py_exchange, spin_until, store

# flag slots
CMD, SEQ, DONE, STEPS, ACTION = range(5)
# commands
IDLE, GO, SLEEP, STOP = 0, 1, 2, 3
_IDLE_POLLS = 1 << 16  # ~20 ms of polling (sched_yield ~0.3 us) before the worker parks
_WAIT_POLLS = 1 << 20  # polls between liveness checks while waiting for a result


@njit(cache=True, nogil=True)
def _serve(flags, idle_polls, h0, z0, classes, unimix, step_w, prior_w, actor_w, hs, zs, acts, raws):
    """The worker's loop. On ``GO``: imagine ``flags[STEPS]`` steps from (h0, z0,
    ``flags[ACTION]``) into the first rows of (hs, zs, acts, raws), then publish
    ``flags[DONE] = flags[SEQ]``. Returns ``SLEEP`` after ``idle_polls`` polls without a
    job (the flag then reads SLEEP), or ``STOP``."""
    while True:
        cmd = load(flags, CMD)
        polls = 0
        while cmd == IDLE:
            polls += 1
            if polls > idle_polls:
                cmd = compare_exchange(flags, CMD, IDLE, SLEEP)
                if cmd == IDLE:
                    return SLEEP
            else:
                cpu_yield()
                cmd = load(flags, CMD)
        if cmd == STOP or compare_exchange(flags, CMD, GO, IDLE) != GO:  # STOP, maybe just now
            store(flags, DONE, flags[SEQ])
            return STOP
        n = flags[STEPS]
        _imagine(
            h0, z0, flags[ACTION], n, classes, unimix, step_w, prior_w, actor_w, hs[:n], zs[:n], acts[:n], raws[:n]
        )
        store(flags, DONE, flags[SEQ])


def _worker_main(flags, wake, args, errors) -> None:
    try:
        while _serve(flags, _IDLE_POLLS, *args) != STOP:
            wake.acquire()
    except BaseException as exc:  # handed to the caller by result()
        errors.append(exc)
        py_exchange(flags, DONE, flags[SEQ])


def _stop_worker(flags, wake) -> None:
    if py_exchange(flags, CMD, STOP) == SLEEP:  # a parked worker is woken to see STOP
        wake.release()


class ImaginationWorker:
    """One background imagination at a time for one :class:`FastRSSM`.

    ``start(h, z_idx, action, steps)`` begins ``imagine_raw(h, z_idx, action, steps)``
    (1 <= steps <= ``max_steps``) and returns at once; ``result()`` waits for it and
    returns fresh (hs, zs, acts, raws) arrays. ``close()`` stops the thread. The inputs are
    copied at ``start``, so the caller may change its own arrays meanwhile.
    """

    def __init__(self, fast: FastRSSM, max_steps: int):
        c = fast.cfg
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        self.fast = fast  # its weights are what the thread reads
        self.max_steps = int(max_steps)
        self._flags = np.zeros(8, dtype=np.int64)
        self._h0 = np.zeros(c.deter, dtype=np.float32)
        self._z0 = np.zeros(c.groups, dtype=np.int64)
        self._out = (
            np.zeros((max_steps, c.deter), dtype=np.float32),
            np.zeros((max_steps, c.groups), dtype=np.int64),
            np.zeros(max_steps, dtype=np.int64),
            np.zeros((max_steps, c.groups * c.classes), dtype=np.float32),
        )
        self._seq = 0
        self._steps = 0
        self.pending = False
        self._errors: list[BaseException] = []
        self._wake = threading.Semaphore(0)
        args = (self._h0, self._z0, c.classes, fast.unimix, fast.step_w, fast.prior_w, fast.actor_w) + self._out
        self._thread = threading.Thread(
            target=_worker_main,
            args=(self._flags, self._wake, args, self._errors),
            name="rfwm-cjepa-imagination",
            daemon=True,
        )
        self._thread.start()
        # a worker that is dropped without close() (or still running at exit) stops too:
        # the thread holds its buffers, not this object
        self._stop = weakref.finalize(self, _stop_worker, self._flags, self._wake)

    def _check_alive(self) -> None:
        if self._errors:
            raise RuntimeError("the imagination worker failed") from self._errors[0]
        if not self._thread.is_alive():
            raise RuntimeError("the imagination worker is closed")

    def start(self, h: np.ndarray, z_idx: np.ndarray, action: int, steps: int) -> None:
        if self.pending:
            raise RuntimeError("a background imagination is pending: take its result() first")
        if not 1 <= steps <= self.max_steps:
            raise ValueError(f"steps must be in 1..{self.max_steps}, got {steps}")
        self._check_alive()
        self._h0[:] = h
        self._z0[:] = z_idx
        f = self._flags
        f[STEPS] = steps
        f[ACTION] = int(action)
        self._seq += 1
        f[SEQ] = self._seq
        self._steps = int(steps)
        self.pending = True
        if py_exchange(f, CMD, GO) == SLEEP:  # the release that publishes the inputs
            self._wake.release()

    def result(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self.pending:
            raise RuntimeError("no background imagination is pending")
        while not spin_until(self._flags, DONE, self._seq, _WAIT_POLLS):
            self._check_alive()
        self.pending = False
        if self._errors:
            raise RuntimeError("the imagination worker failed") from self._errors[0]
        n = self._steps
        return tuple(a[:n].copy() for a in self._out)

    def close(self) -> None:
        """Wait for a pending job (its result is dropped) and stop the thread."""
        if not self._thread.is_alive():
            return
        if self.pending:
            spin_until(self._flags, DONE, self._seq, 1 << 62)
            self.pending = False
        self._stop()
        self._thread.join()
