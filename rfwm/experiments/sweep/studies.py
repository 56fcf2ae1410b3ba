"""Study post-processing: what a grid with ``study = "<name>"`` computes once its cells finish.

A study is its options (a :class:`~rfwm.experiments.spec.Spec`, the grid's
``[study_options]`` table), ``check(grid, tasks, options)``, run with the other validation
before the first cell, and ``post(output, grid, results, options) -> dict`` (the summary), run
after every cell finished (``results``: :class:`~rfwm.experiments.sweep.records.CellResult`).

- ``wjepa``: each trained W-JEPA on the same fresh held-out laps: L_P at the horizon, its
  spread, the last-value baseline and the generation time T_G against the swept parameter
  (``sweep_<repr>_<param>.json/.csv/.png``, read by ``rfwm eval-wjepa --sweeps``).
- ``resilience``: E7/E8 rows (``resilience.json/.csv``), ``e7_reward.png``, ``e8_grid.png``.
- ``transfer``: environment steps to the first lap, CarRacing-pretrained vs from scratch
  (``transfer.json/.csv/.png``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from rfwm.experiments.sweep import study_resilience, study_transfer, study_wjepa


@dataclass(frozen=True)
class Study:
    options: type
    check: Callable
    post: Callable


STUDIES: dict[str, Study] = {
    "wjepa": Study(study_wjepa.WJEPAStudyOptions, study_wjepa.check, study_wjepa.post),
    "resilience": Study(study_resilience.ResilienceStudyOptions, study_resilience.check, study_resilience.post),
    "transfer": Study(study_transfer.TransferStudyOptions, study_transfer.check, study_transfer.post),
}
