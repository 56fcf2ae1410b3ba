"""Structured RF representations: spectrograms, delay embeddings, persistence diagrams and images."""
from .persistence import delay_embedding, persistence_diagrams
from .persistence_image import persistence_image
from .spectrogram import StreamingSpectrogram, spectrogram
from .spectrogram_windows import sliding_spectrograms
from .windows import StreamingPersistenceImages, fit_image_ranges, persistence_images, windowed_diagrams

__all__ = ["spectrogram", "sliding_spectrograms", "StreamingSpectrogram", "delay_embedding", "persistence_diagrams",
           "persistence_image", "persistence_images", "StreamingPersistenceImages", "windowed_diagrams",
           "fit_image_ranges"]
