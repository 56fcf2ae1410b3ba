"""rfwm: structured RF representations, wireless world models and communication-aware robot control."""
from .errors import InputError
from .representations import (StreamingPersistenceImages, StreamingSpectrogram, delay_embedding, fit_image_ranges,
                              persistence_diagrams, persistence_image, persistence_images, spectrogram, windowed_diagrams)

__version__ = "0.1.0"
__all__ = ["InputError", "spectrogram", "StreamingSpectrogram", "delay_embedding", "persistence_diagrams",
           "persistence_image", "persistence_images", "StreamingPersistenceImages", "windowed_diagrams",
           "fit_image_ranges", "__version__"]
