"""Structured RF representations: spectrograms, delay embeddings, persistence diagrams and images."""
from .persistence import delay_embedding, persistence_diagrams
from .persistence_image import persistence_image
from .spectrogram import StreamingSpectrogram, spectrogram
from .windows import StreamingPersistenceImages, fit_image_ranges, persistence_images, windowed_diagrams

__all__ = ["spectrogram", "StreamingSpectrogram", "delay_embedding", "persistence_diagrams",
           "persistence_image", "persistence_images", "StreamingPersistenceImages", "windowed_diagrams",
           "fit_image_ranges"]
