"""Experiment grids: cells from a TOML grid file, run locally or on Ray, restartable, then an
optional study.

- :mod:`~rfwm.experiments.sweep.grid`: the grid file (kind, [fixed], [axes], [[blocks]],
  study) and its cells, with unique folder names and content hashes.
- :mod:`~rfwm.experiments.sweep.kinds`: the cell kinds, ``kind -> (spec class, run function)``.
- :mod:`~rfwm.experiments.sweep.engine`: running cells in a process pool or as Ray tasks,
  skipping finished ones and retrying failed ones.
- :mod:`~rfwm.experiments.sweep.run`: a whole sweep (:class:`SweepSpec`, :func:`run_sweep`):
  every cell validated up front, then run, recorded (sweep.json, cells.csv) and studied.
- :mod:`~rfwm.experiments.sweep.studies`: post-processing of the wjepa, resilience and
  transfer studies; :mod:`~rfwm.experiments.sweep.aliases`: the grids of the study commands.
"""
