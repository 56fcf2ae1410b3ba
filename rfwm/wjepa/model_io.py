"""Building, saving and loading trained W-JEPA models (torch checkpoints, weights_only)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from rfwm.checkpoints import load_checkpoint

from .features import ReprConfig, feature_shapes
from .networks import WJEPA, WJEPAConfig
from .trainer import CHECKPOINT_FORMAT


def build_model(repr_cfg: ReprConfig, csi_shape: tuple[int, int, int], conditioned: bool = True,
                horizon: int = 5, **overrides) -> WJEPA:
    shape, side = feature_shapes(repr_cfg, csi_shape)
    cfg = WJEPAConfig(input_shape=shape, side_dim=int(np.prod(side)) if side else 0, kind=repr_cfg.kind,
                      conditioned=conditioned, horizon=horizon, **overrides)
    return WJEPA(cfg)


@dataclass
class LoadedWJEPA:
    model: WJEPA
    repr_cfg: ReprConfig
    meta: dict          # training config, data, C-JEPA checkpoint hash, baselines, history

    @property
    def horizon(self) -> int:
        return self.model.cfg.horizon


def load_wjepa(path: str | Path) -> LoadedWJEPA:
    """A trained W-JEPA from ``rfwm train-wjepa`` (its best-validation weights)."""
    st = load_checkpoint(path, CHECKPOINT_FORMAT)
    cfg = WJEPAConfig.from_dict(st["config"])
    model = WJEPA(cfg)
    state = dict(st["state"])
    if not any(k.startswith("target_encoder.") for k in state):    # shipped files omit the EMA copy
        state.update({"target_encoder." + k[len("encoder."):]: v for k, v in state.items() if k.startswith("encoder.")})
    model.load_state_dict(state)
    model.eval()
    return LoadedWJEPA(model, ReprConfig.from_dict(st["repr"]), st["meta"])


def model_record(model: WJEPA, repr_cfg: ReprConfig, state: dict, meta: dict) -> dict:
    """The trained-model file: weights without the EMA target encoder (only training needs
    it; resuming uses the .ckpt.pt), configs and metadata."""
    state = {k: v for k, v in state.items() if not k.startswith("target_encoder.")}
    return {"format": CHECKPOINT_FORMAT, "config": model.cfg.to_dict(), "repr": repr_cfg.to_dict(),
            "state": state, "meta": meta}


class _PredictWithSide(torch.nn.Module):
    def __init__(self, model: WJEPA):
        super().__init__()
        self.model = model

    def forward(self, x, side, h, z):
        return self.model.predict_power(x, side, h, z)


class _PredictNoSide(torch.nn.Module):
    def __init__(self, model: WJEPA):
        super().__init__()
        self.model = model

    def forward(self, x, h, z):
        return self.model.predict_power(x, None, h, z)


def _traced(model: WJEPA, x, side, h, z):
    """A frozen TorchScript trace of ``predict_power`` for one step's shapes (cached on the
    model): the same arithmetic with ~2x less Python overhead per control step."""
    key = (tuple(x.shape), None if side is None else tuple(side.shape), tuple(h.shape), tuple(z.shape))
    cache = model.__dict__.setdefault("_rfwm_traced", {})
    if key not in cache:
        import warnings
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)   # shapes are fixed per step
            warnings.simplefilter("ignore", DeprecationWarning)        # torch.jit.trace, still supported
            if side is None:
                fn = torch.jit.trace(_PredictNoSide(model).eval(), (x, h, z), check_trace=False)
            else:
                fn = torch.jit.trace(_PredictWithSide(model).eval(), (x, side, h, z), check_trace=False)
            cache[key] = torch.jit.freeze(fn.eval())
    return cache[key]


@torch.inference_mode()
def predict_step(model: WJEPA, q: dict, h_imag: np.ndarray, z_imag: np.ndarray) -> np.ndarray:
    """One control step: q_t (features of :class:`OnlineRepresentation`) and the imagined
    latents (H, D), (H, groups) -> p_hat_{t+k|t} (H,) W, k = 1..H. Runs a traced copy of
    the model (equal to ``model.predict_power`` to float precision, tested); the weights are
    frozen into it, so retrace (``model.__dict__.pop("_rfwm_traced")``) after changing them."""
    x = torch.from_numpy(np.ascontiguousarray(q["x"], np.float32))[None]
    side = torch.from_numpy(np.ascontiguousarray(q["side"], np.float32))[None] if "side" in q else None
    h = torch.from_numpy(np.ascontiguousarray(h_imag, np.float32))[None]
    z = torch.from_numpy(np.ascontiguousarray(z_imag).astype(np.int64))[None]
    fn = _traced(model, x, side, h, z)
    out = fn(x, h, z) if side is None else fn(x, side, h, z)
    return out[0, 1:].numpy().astype(np.float64)
