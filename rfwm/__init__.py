"""rfwm: structured RF representations, wireless world models and communication-aware robot control.

The representations are re-exported here and imported on first use, so ``import rfwm``
(and every ``rfwm --help``) stays cheap until a kernel is needed.

Example::

    import numpy as np
    import rfwm
    csi = np.random.default_rng(0).standard_normal((3, 8, 16, 256)) + 0j    # time on the last axis
    S = rfwm.spectrogram(csi, segment_length=64)     # (3, 8, 16, 64, 7): frequency bins x segments
"""

from rfwm.infra.numba_cache import configure as _configure_numba_cache

_configure_numba_cache()  # before any kernel module is imported (see rfwm.infra.numba_cache)

from rfwm.infra.errors import InputError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["InputError", "__version__"]


def __getattr__(name: str):
    """The representations (``rfwm.representations.__all__``), imported on first use."""
    if not name.startswith("_"):
        import rfwm.representations as representations

        if name in representations.__all__:
            return getattr(representations, name)
    raise AttributeError(f"module 'rfwm' has no attribute {name!r}")
