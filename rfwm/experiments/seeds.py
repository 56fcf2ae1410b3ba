"""The one list of seeds: which ones choose things and which ones report them.

* :data:`CALIBRATION_SEEDS` are the only seeds any threshold, margin or default of rfwm
  was chosen on (the scheduler's margin and surprise threshold, the detector, the
  resilience ratio and epochs, the study's designs). Runs on them may be looked at freely.
* :data:`EVALUATION_SEEDS` are used for reported numbers only: no default is ever tuned on
  them. A comparison uses at least :data:`MIN_EVALUATION_SEEDS` of them, with a 95 %
  interval (:func:`rfwm.experiments.intervals.mean_interval`).

The two sets are disjoint (:func:`check_seed_sets`, checked by the test suite).

Example::

    from rfwm.experiments.seeds import evaluation_seeds
    evaluation_seeds(8)         # (1000, 1001, ..., 1007)
"""

from __future__ import annotations

from rfwm.infra.errors import InputError

#: seeds 0-23: every default was chosen on (some of) these
CALIBRATION_SEEDS: tuple[int, ...] = tuple(range(0, 24))
#: seeds 1000-1031: reported numbers only
EVALUATION_SEEDS: tuple[int, ...] = tuple(range(1000, 1032))
#: the fewest evaluation seeds a reported comparison may use
MIN_EVALUATION_SEEDS = 8


def check_seed_sets() -> None:
    """Raise if a seed is in both sets."""
    both = sorted(set(CALIBRATION_SEEDS) & set(EVALUATION_SEEDS))
    if both:
        raise ValueError(f"calibration and evaluation seeds overlap: {both}")


def evaluation_seeds(n: int = MIN_EVALUATION_SEEDS) -> tuple[int, ...]:
    """The first ``n`` evaluation seeds (``MIN_EVALUATION_SEEDS <= n <= len(EVALUATION_SEEDS)``)."""
    if not MIN_EVALUATION_SEEDS <= n <= len(EVALUATION_SEEDS):
        raise InputError(f"evaluation seeds: expected {MIN_EVALUATION_SEEDS}..{len(EVALUATION_SEEDS)} of them, got {n}")
    return EVALUATION_SEEDS[:n]


def seed_role(seed: int) -> str:
    """``"calibration"``, ``"evaluation"`` or ``"other"``."""
    if seed in CALIBRATION_SEEDS:
        return "calibration"
    return "evaluation" if seed in EVALUATION_SEEDS else "other"
