"""Infrastructure shared by every part of rfwm: input errors, safe loading and atomic writing,
checkpoints, the shipped-model registry, the numba cache, CPU counts and the numba building
blocks for batch-1 inference.

Kept import-light: importing :mod:`rfwm.infra` loads no kernel and no torch.
"""
