"""W-JEPA training: eqs. (wjepa_loss) and (power_loss) over H-step rollouts, EMA targets,
per-epoch learning-rate decay, validation-based model selection, checkpoints and resume.

Loss per minibatch of start steps t (B of them), k = 1..H:

    L_W = mean_k || c_hat_{t+k|t} - sg(c_bar_{t+k}) ||^2 / latent      (c_bar: EMA encoder)
    L_P = mean_{k=0..H} | p_hat_{t+k|t} - p_{t+k} |                     (W; k = 0 decodes c_t)
    L   = L_P / power_scale + latent_weight * L_W + variance_weight * V(c_t)

Collapse guard: the encoder output is LayerNorm-ed (fixed per-sample scale), targets come
from the slow EMA copy, and V is a VICReg-style hinge on the batch standard deviation of
every latent dimension; L_P also anchors the latent to the channel.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

import numpy as np
import torch

from rfwm.cjepa.losses import variance_hinge
from rfwm.experiments.wjepa import TrainWJEPASpec as _Spec
from rfwm.wjepa.dataset import EpisodeData, WindowSampler
from rfwm.wjepa.networks import WJEPA

CHECKPOINT_FORMAT = "rfwm-wjepa/1"


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; those ``rfwm train-wjepa`` exposes default to its spec's."""

    epochs: int = _Spec.epochs
    batch: int = _Spec.batch
    lr: float = _Spec.lr  # the paper's 5e-3 oscillated on this data (README)
    lr_decay: float = _Spec.lr_decay  # per epoch
    weight_decay: float = _Spec.weight_decay
    ema: float = _Spec.ema
    power_scale: float = 0.01  # W; L_P is divided by it
    latent_weight: float = 1.0
    variance_weight: float = 1.0
    variance_target: float = 0.5
    grad_clip: float = 100.0
    threads: int = _Spec.threads

    def to_dict(self) -> dict:
        return asdict(self)


def _tensor(a):
    return None if a is None else torch.from_numpy(np.ascontiguousarray(a))


def batch_loss(model: WJEPA, b: dict, cfg: TrainConfig) -> tuple[torch.Tensor, dict]:
    x, side = _tensor(b["x"]), _tensor(b["side"])
    B, K1 = x.shape[:2]
    c0 = model.encoder(x[:, 0], None if side is None else side[:, 0])
    c_hat = model.rollout(c0, _tensor(b["h"]), _tensor(b["z"]))
    with torch.no_grad():
        flat_side = None if side is None else side[:, 1:].reshape(B * (K1 - 1), -1)
        target = model.target_encoder(x[:, 1:].reshape((B * (K1 - 1),) + x.shape[2:]), flat_side)
        target = target.reshape(B, K1 - 1, -1)
    latent = ((c_hat - target) ** 2).mean()
    p_hat = model.power_head(torch.cat([c0[:, None], c_hat], 1))
    power_err = (p_hat - _tensor(b["power"])).abs()
    var = variance_hinge(c0, cfg.variance_target)
    loss = power_err.mean() / cfg.power_scale + cfg.latent_weight * latent + cfg.variance_weight * var
    with torch.no_grad():
        metrics = {
            "loss": float(loss),
            "L_W": float(latent),
            "L_P": float(power_err.mean()),
            "L_P_H": float(power_err[:, -1].mean()),
            "var": float(var),
        }
    return loss, metrics


@torch.no_grad()
def predict_episode(model: WJEPA, e: EpisodeData, chunk: int = 2048) -> np.ndarray:
    """p_hat_{t+k|t} for every step t of an episode: (T+1, H) W, k = 1..H."""
    model.eval()
    out = []
    for i in range(0, e.x.shape[0], chunk):
        sl = slice(i, i + chunk)
        side = None if e.side is None else _tensor(e.side[sl])
        p = model.predict_power(_tensor(e.x[sl]), side, torch.from_numpy(e.h[sl].astype(np.float32)), _tensor(e.z[sl]))
        out.append(p[:, 1:].numpy())
    return np.concatenate(out).astype(np.float64)


def episode_errors(model: WJEPA, episodes: list[EpisodeData]) -> np.ndarray:
    """|p_hat_{t+k|t} - p_{t+k}| over all starts of all episodes: (N, H)."""
    from rfwm.wjepa.baselines import horizon_errors

    return np.concatenate([horizon_errors(e.power.astype(np.float64), predict_episode(model, e)) for e in episodes])


class Trainer:
    def __init__(self, model: WJEPA, cfg: TrainConfig, train: list[EpisodeData], val: list[EpisodeData]):
        self.model, self.cfg = model, cfg
        self.sampler = WindowSampler(train, model.cfg.horizon)
        self.val = val
        self.opt = torch.optim.AdamW(list(model.trainable_parameters()), lr=cfg.lr, weight_decay=cfg.weight_decay)
        self.sched = torch.optim.lr_scheduler.ExponentialLR(self.opt, gamma=cfg.lr_decay)
        self.epoch = 0
        self.history: list[dict] = []
        self.best_state: dict | None = None
        self.best_score = float("inf")

    def fit_normalization(self, train: list[EpisodeData]) -> None:
        x = torch.from_numpy(np.concatenate([e.x for e in train]))
        side = torch.from_numpy(np.concatenate([e.side for e in train])) if train[0].side is not None else None
        self.model.encoder.fit_normalization(x, side)
        self.model.update_target(0.0)

    def run_epoch(self, rng: np.random.Generator, progress=None) -> dict:
        m, cfg = self.model, self.cfg
        m.train()
        rows = []
        for b in self.sampler.epoch(rng, cfg.batch):
            loss, metrics = batch_loss(m, b, cfg)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(list(m.trainable_parameters()), cfg.grad_clip)
            self.opt.step()
            m.update_target(cfg.ema)
            rows.append(metrics)
            if progress is not None:
                progress(1)
        self.sched.step()
        self.epoch += 1
        row = {"epoch": self.epoch, "lr": self.opt.param_groups[0]["lr"]}
        row.update({k: float(np.mean([r[k] for r in rows])) for k in rows[0]})
        if self.val:
            err = episode_errors(m, self.val)
            row["val_L_P_H"] = float(err[:, -1].mean())
            row["val_L_P_mean"] = float(err.mean())
            score = row["val_L_P_mean"]
        else:
            score = row["L_P"]
        if score < self.best_score:
            self.best_score, self.best_state = score, copy.deepcopy(m.state_dict())
            row["best"] = 1.0
        else:
            row["best"] = 0.0
        self.history.append(row)
        return row

    def state(self) -> dict:
        return {
            "model": self.model.state_dict(),
            "optimizer": self.opt.state_dict(),
            "scheduler": self.sched.state_dict(),
            "epoch": self.epoch,
            "history": self.history,
            "best_state": self.best_state,
            "best_score": self.best_score,
        }

    def load_state(self, st: dict) -> None:
        self.model.load_state_dict(st["model"])
        self.opt.load_state_dict(st["optimizer"])
        self.sched.load_state_dict(st["scheduler"])
        self.epoch, self.history = int(st["epoch"]), list(st["history"])
        self.best_state, self.best_score = st["best_state"], float(st["best_score"])
