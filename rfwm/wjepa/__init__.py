"""W-JEPA: wireless world model over CSI / spectrogram / persistence-image observations,
conditioned on the C-JEPA control latents (h, z), with an uplink-power head."""

from rfwm.wjepa.features import REPRESENTATIONS, OnlineRepresentation, ReprConfig, episode_features

__all__ = ["REPRESENTATIONS", "ReprConfig", "OnlineRepresentation", "episode_features"]
