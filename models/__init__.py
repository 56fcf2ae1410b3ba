"""The shipped trained models (package data ``rfwm.models``): C-JEPA, W-JEPA per
representation, the DQN, ViT and VAE baselines and the detector calibration. Resolve them
through :func:`rfwm.infra.model_registry.shipped_model`, never by path."""
