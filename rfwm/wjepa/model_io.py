"""Building, saving and loading trained W-JEPA models (torch checkpoints, weights_only)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.infra.checkpoints import checkpoint_errors, load_checkpoint
from rfwm.wjepa.features import ReprConfig, feature_shapes
from rfwm.wjepa.networks import WJEPA, WJEPAConfig
from rfwm.wjepa.trainer import CHECKPOINT_FORMAT


def build_model(
    repr_cfg: ReprConfig, csi_shape: tuple[int, int, int], conditioned: bool = True, horizon: int = 5, **overrides
) -> WJEPA:
    shape, side = feature_shapes(repr_cfg, csi_shape)
    cfg = WJEPAConfig(
        input_shape=shape,
        side_dim=int(np.prod(side)) if side else 0,
        kind=repr_cfg.kind,
        conditioned=conditioned,
        horizon=horizon,
        **overrides,
    )
    return WJEPA(cfg)


@dataclass
class LoadedWJEPA:
    model: WJEPA
    repr_cfg: ReprConfig
    meta: dict  # training config, data, C-JEPA checkpoint hash, baselines, history

    @property
    def horizon(self) -> int:
        return self.model.cfg.horizon


def load_wjepa(path: str | Path) -> LoadedWJEPA:
    """A trained W-JEPA from ``rfwm train-wjepa`` (its best-validation weights)."""
    st = load_checkpoint(path, CHECKPOINT_FORMAT, keys=("config", "repr", "state", "meta"))
    with checkpoint_errors(path, CHECKPOINT_FORMAT):
        cfg = WJEPAConfig.from_dict(st["config"])
        model = WJEPA(cfg)
        state = dict(st["state"])
        if not any(k.startswith("target_encoder.") for k in state):  # shipped files omit the EMA copy
            state.update(
                {"target_encoder." + k[len("encoder.") :]: v for k, v in state.items() if k.startswith("encoder.")}
            )
        model.load_state_dict(state)
        model.eval()
        return LoadedWJEPA(model, ReprConfig.from_dict(st["repr"]), st["meta"])


def model_record(model: WJEPA, repr_cfg: ReprConfig, state: dict, meta: dict) -> dict:
    """The trained-model file: weights without the EMA target encoder (only training needs
    it; resuming uses the .ckpt.pt), configs and metadata."""
    state = {k: v for k, v in state.items() if not k.startswith("target_encoder.")}
    return {
        "format": CHECKPOINT_FORMAT,
        "config": model.cfg.to_dict(),
        "repr": repr_cfg.to_dict(),
        "state": state,
        "meta": meta,
    }


def predict_step(model: WJEPA, q: dict, h_imag: np.ndarray, z_imag: np.ndarray) -> np.ndarray:
    """One control step: q_t (features of :class:`OnlineRepresentation`) and the imagined
    latents (H, D), (H, groups) -> p_hat_{t+k|t} (H,) W, k = 1..H. Runs the single numba
    call of :class:`rfwm.wjepa.fast_step.FastPredictor` (equal to ``model.predict_power``
    to float32 rounding, tested), built once per model from its weights: drop it
    (``model.__dict__.pop("_rfwm_fast")``) after changing them."""
    fast = model.__dict__.get("_rfwm_fast")
    if fast is None:
        from rfwm.wjepa.fast_step import FastPredictor

        fast = model.__dict__["_rfwm_fast"] = FastPredictor(model)
    return fast(q["x"], q.get("side"), h_imag, z_imag)
