"""Atomic int64 flags in a numpy array, for handing work between threads without the GIL.

``load``/``store``/``exchange``/``compare_exchange`` are numba intrinsics (acquire loads,
release stores, acq_rel read-modify-writes on ``flags[i]``), usable inside ``@njit``
kernels; :func:`spin_until` and the ``py_*`` wrappers are the same operations callable
from Python. A spinning thread calls ``sched_yield`` between polls (~0.3 us here), so it
hands its CPU to any other runnable thread while it waits.

Why not a ``threading`` primitive: waking a thread that sleeps on one costs ~50 us on
this project's VM (a halted vCPU), more than the work it would hand over.
"""

from __future__ import annotations

from numba import njit, types
from numba.extending import intrinsic

cpu_yield = types.ExternalFunction("sched_yield", types.int32())


def _element_ptr(context, builder, ary_type, ary, index):
    ary = context.make_array(ary_type)(context, builder, ary)
    return builder.gep(ary.data, [index])


def _check(arr):
    if not (isinstance(arr, types.Array) and arr.dtype == types.int64 and arr.layout == "C"):
        raise TypeError(f"atomic flags need a C-contiguous int64 array, got {arr}")


@intrinsic
def load(typingctx, flags, index):
    """``flags[index]`` with acquire ordering."""
    _check(flags)

    def codegen(context, builder, sig, args):
        return builder.load_atomic(_element_ptr(context, builder, sig.args[0], args[0], args[1]), "acquire", 8)

    return types.int64(flags, index), codegen


@intrinsic
def store(typingctx, flags, index, value):
    """``flags[index] = value`` with release ordering."""
    _check(flags)

    def codegen(context, builder, sig, args):
        value = context.cast(builder, args[2], sig.args[2], types.int64)
        builder.store_atomic(value, _element_ptr(context, builder, sig.args[0], args[0], args[1]), "release", 8)
        return context.get_dummy_value()

    return types.void(flags, index, value), codegen


@intrinsic
def exchange(typingctx, flags, index, value):
    """Set ``flags[index] = value``; returns the old value (acq_rel)."""
    _check(flags)

    def codegen(context, builder, sig, args):
        value = context.cast(builder, args[2], sig.args[2], types.int64)
        return builder.atomic_rmw(
            "xchg", _element_ptr(context, builder, sig.args[0], args[0], args[1]), value, "acq_rel"
        )

    return types.int64(flags, index, value), codegen


@intrinsic
def compare_exchange(typingctx, flags, index, expected, value):
    """If ``flags[index] == expected`` set it to ``value``; returns the old value (acq_rel)."""
    _check(flags)

    def codegen(context, builder, sig, args):
        ptr = _element_ptr(context, builder, sig.args[0], args[0], args[1])
        exp = context.cast(builder, args[2], sig.args[2], types.int64)
        val = context.cast(builder, args[3], sig.args[3], types.int64)
        pair = builder.cmpxchg(ptr, exp, val, "acq_rel", "acquire")
        return builder.extract_value(pair, 0)

    return types.int64(flags, index, expected, value), codegen


@njit(cache=True, nogil=True)
def spin_until(flags, index, value, max_polls):
    """Poll until ``flags[index] == value`` (True) or ``max_polls`` polls passed (False);
    the GIL is released meanwhile."""
    for _ in range(max_polls):
        if load(flags, index) == value:
            return True
        cpu_yield()
    return load(flags, index) == value


@njit(cache=True, nogil=True)
def py_load(flags, index):
    return load(flags, index)


@njit(cache=True, nogil=True)
def py_store(flags, index, value):
    store(flags, index, value)


@njit(cache=True, nogil=True)
def py_exchange(flags, index, value):
    return exchange(flags, index, value)
