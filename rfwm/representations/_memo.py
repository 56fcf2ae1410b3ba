"""Memoising set-up work for calls whose parameters may or may not be hashable."""

from __future__ import annotations

from functools import lru_cache, wraps


def memoised_when_hashable(maxsize: int = 128):
    """Decorator: cache ``fn``'s results for hashable arguments (names, numbers, tuples of
    them); arguments that cannot be hashed (lists, arrays, dicts) call ``fn`` directly.
    Exceptions are never cached. The cached results are shared: return read-only arrays."""

    def decorate(fn):
        cached = lru_cache(maxsize=maxsize)(fn)

        @wraps(fn)
        def call(*args):
            try:
                return cached(*args)
            except TypeError:  # an unhashable argument: set up per call
                return fn(*args)

        return call

    return decorate
