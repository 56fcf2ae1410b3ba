"""Lazy re-exports for package ``__init__`` files (PEP 562).

A subpackage lists its public names once; each is imported from its module on first
access, so ``import rfwm.sim_bridge.robot`` stays cheap until a name that needs PyBullet,
gymnasium or Sionna is used.

Example::

    __getattr__, __dir__, __all__ = lazy_exports(__name__, {"RoadLoopEnv": "env"})
"""

from __future__ import annotations

import importlib


def lazy_exports(package: str, names: dict[str, str]):
    """``(__getattr__, __dir__, __all__)`` for ``package`` whose public ``names`` map to the
    submodule (relative to ``package``) that defines each."""

    def __getattr__(name: str):
        module = names.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{module}"), name)

    def __dir__() -> list[str]:
        return sorted(names)

    return __getattr__, __dir__, sorted(names)
