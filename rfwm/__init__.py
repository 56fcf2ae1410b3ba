"""rfwm: structured RF representations, wireless world models and communication-aware robot control."""
from rfwm.infra.numba_cache import configure as _configure_numba_cache

_configure_numba_cache()      # before any kernel module is imported (see rfwm.infra.numba_cache)

from rfwm.infra.errors import InputError  # noqa: E402
from rfwm.representations import (StreamingPersistenceImages, StreamingSpectrogram,  # noqa: E402
                              delay_embedding, fit_image_ranges, persistence_diagrams, persistence_image,
                              persistence_images, sliding_spectrograms, spectrogram, windowed_diagrams)

__version__ = "0.1.0"
__all__ = ["InputError", "spectrogram", "sliding_spectrograms", "StreamingSpectrogram", "delay_embedding", "persistence_diagrams",
           "persistence_image", "persistence_images", "StreamingPersistenceImages", "windowed_diagrams",
           "fit_image_ranges", "__version__"]
