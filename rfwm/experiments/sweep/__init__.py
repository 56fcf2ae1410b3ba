"""Experiment grids: cells from a TOML grid file, run locally or on Ray, restartable."""
