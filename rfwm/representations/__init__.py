"""Structured RF representations: spectrograms, delay embeddings, persistence diagrams and images."""

from rfwm.representations.persistence import delay_embedding, persistence_diagrams
from rfwm.representations.persistence_image import persistence_image
from rfwm.representations.sliding_persistence import (
    StreamingPersistenceImages,
    fit_image_ranges,
    persistence_images,
    windowed_diagrams,
)
from rfwm.representations.sliding_spectrogram import sliding_spectrograms
from rfwm.representations.spectrogram import StreamingSpectrogram, spectrogram

__all__ = [
    "spectrogram",
    "sliding_spectrograms",
    "StreamingSpectrogram",
    "delay_embedding",
    "persistence_diagrams",
    "persistence_image",
    "persistence_images",
    "StreamingPersistenceImages",
    "windowed_diagrams",
    "fit_image_ranges",
]
