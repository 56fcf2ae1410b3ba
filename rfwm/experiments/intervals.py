"""Means with 95 % bootstrap intervals over seeds, through :func:`scipy.stats.bootstrap`.

Every comparison rfwm reports is a mean over evaluation seeds with a percentile-bootstrap
interval; a difference between two schedules run on the same seeds is bootstrapped over
the seeds as pairs (the seed fixes the start pose, so paired runs share its luck).

Example::

    mean, lo, hi = mean_interval([52.1, 52.4, 51.9, 52.0, 58.3, 52.2, 52.5, 52.0])
    saving, lo, hi = paired_saving(energy_a, energy_b)    # 1 - mean(a) / mean(b)
"""

from __future__ import annotations

import numpy as np

LEVEL = 0.95
RESAMPLES = 9999
BOOTSTRAP_SEED = 0  # the intervals are reproducible: the resampling has its own fixed seed


def mean_interval(values, level: float = LEVEL) -> tuple[float | None, float | None, float | None]:
    """(mean, low, high) of ``values`` (None entries dropped); the interval is None with
    fewer than 2 values, and the mean itself when all values are equal."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    if v.size == 0:
        return None, None, None
    mean = float(v.mean())
    if v.size < 2:
        return mean, None, None
    if np.all(v == v[0]):
        return mean, mean, mean
    from scipy.stats import bootstrap

    ci = bootstrap(
        (v,), np.mean, confidence_level=level, n_resamples=RESAMPLES, method="percentile", random_state=BOOTSTRAP_SEED
    ).confidence_interval
    return mean, float(ci.low), float(ci.high)


def paired_saving(a, b, level: float = LEVEL) -> tuple[float, float | None, float | None]:
    """(1 - mean(a) / mean(b), low, high) over the seeds as pairs (``a[i]`` and ``b[i]`` on
    the same seed): the share of ``b``'s cost that ``a`` saves."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"paired values need the same, non-zero length, got {a.size} and {b.size}")
    saving = float(1.0 - a.mean() / b.mean())
    if a.size < 2:
        return saving, None, None
    ratio = a / b
    if np.all(a == a[0]) and np.all(b == b[0]) or np.all(ratio == ratio[0]):
        return saving, saving, saving
    from scipy.stats import bootstrap

    ci = bootstrap(
        (a, b),
        lambda x, y, axis=-1: 1.0 - x.mean(axis=axis) / y.mean(axis=axis),
        paired=True,
        vectorized=True,
        confidence_level=level,
        n_resamples=RESAMPLES,
        method="percentile",
        random_state=BOOTSTRAP_SEED,
    ).confidence_interval
    return saving, float(ci.low), float(ci.high)
