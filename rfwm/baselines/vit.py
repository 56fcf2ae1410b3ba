"""The ViT-token predictive baseline of E6 (the paper's "predictive approaches based on ViTs").

The robot runs a small ViT on its CarRacing-style observation and sends the patch tokens
(196 tokens x 128, float16: :data:`rfwm.link.model.VIT_TOKEN_BITS`) instead of a compact latent.
The controller acts on the tokens; when an uplink is lost it predicts the next tokens
from the last ones and the action it sent, and acts on the prediction (the token-space
analogue of C-JEPA's imagination). Trained on collected episodes: behaviour cloning of
the PID teacher's labels on the encoded tokens and on one-step predicted tokens, plus the
token prediction loss against the (stop-gradient) tokens of the next frame.

Shapes: observation (B, 64, 64, 3) uint8 -> average-pooled to 56 x 56 -> 4 x 4 patches ->
tokens (B, 196, 128).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from rfwm.observation import normalize

VIT_FORMAT = "rfwm-vit/1"


@dataclass(frozen=True)
class ViTConfig:
    size: int = 56  # observations are pooled to size x size
    patch: int = 4  # -> (size / patch)^2 = 196 tokens
    dim: int = 128  # token width (the payload: 196 x 128)
    depth: int = 1  # scaled down for a 1-core CPU (as C-JEPA is)
    heads: int = 4
    mlp: int = 256
    actions: int = 5
    pred_scale: float = 1.0  # weight of the token prediction loss
    imagined_bc_scale: float = 0.5  # weight of cloning the teacher on predicted tokens

    @property
    def tokens(self) -> int:
        return (self.size // self.patch) ** 2

    def to_dict(self) -> dict:
        return asdict(self)


def _block(cfg: ViTConfig) -> nn.TransformerEncoderLayer:
    return nn.TransformerEncoderLayer(cfg.dim, cfg.heads, cfg.mlp, dropout=0.0, batch_first=True, norm_first=True)


class ViTBaseline(nn.Module):
    """``encode(img)`` -> tokens; ``act_logits(tokens)``; ``predict(tokens, action)``."""

    def __init__(self, cfg: ViTConfig = ViTConfig()):
        super().__init__()
        self.cfg = cfg
        self.patchify = nn.Conv2d(3, cfg.dim, cfg.patch, stride=cfg.patch)
        self.pos = nn.Parameter(torch.zeros(1, cfg.tokens, cfg.dim))
        nn.init.normal_(self.pos, std=0.02)
        self.encoder = nn.Sequential(*[_block(cfg) for _ in range(cfg.depth)])
        self.enc_norm = nn.LayerNorm(cfg.dim)
        self.action_embed = nn.Embedding(cfg.actions, cfg.dim)
        self.predictor = _block(cfg)
        self.pred_norm = nn.LayerNorm(cfg.dim)
        self.policy = nn.Sequential(
            nn.LayerNorm(cfg.dim), nn.Linear(cfg.dim, cfg.dim), nn.ELU(), nn.Linear(cfg.dim, cfg.actions)
        )

    def encode(self, img: torch.Tensor) -> torch.Tensor:
        """(B, 3, 64, 64) in [-0.5, 0.5] -> tokens (B, 196, dim)."""
        x = F.adaptive_avg_pool2d(img, self.cfg.size)
        t = self.patchify(x).flatten(2).transpose(1, 2) + self.pos
        return self.enc_norm(self.encoder(t))

    def predict(self, tokens: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Tokens of the next frame from these tokens and the action (B,) taken."""
        x = tokens + self.action_embed(action)[:, None, :]
        return self.pred_norm(tokens + self.predictor(x))

    def act_logits(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.policy(tokens.mean(1))


def vit_loss(
    model: ViTBaseline,
    obs: torch.Tensor,
    next_obs: torch.Tensor,
    action: torch.Tensor,
    expert: torch.Tensor,
    next_expert: torch.Tensor,
) -> tuple[torch.Tensor, dict]:
    """Transitions: images (B, 3, 64, 64) at t and t+1, the executed a_t (B,) and the
    teacher's labels at t and t+1 (B,). Returns the loss and its parts."""
    cfg = model.cfg
    tok = model.encode(obs)
    with torch.no_grad():
        target = model.encode(next_obs)
    pred = model.predict(tok, action)
    bc = F.cross_entropy(model.act_logits(tok), expert)
    pred_loss = F.mse_loss(pred, target)
    bc_imag = F.cross_entropy(model.act_logits(pred), next_expert)
    loss = bc + cfg.pred_scale * pred_loss + cfg.imagined_bc_scale * bc_imag
    acc = (model.act_logits(tok).argmax(-1) == expert).float().mean()
    return loss, {
        "loss": loss.item(),
        "bc": bc.item(),
        "pred": pred_loss.item(),
        "bc_imagined": bc_imag.item(),
        "accuracy": acc.item(),
    }


def transitions(episodes: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(episode, t) index pairs of every step with a teacher label at t and t+1."""
    idx = []
    for e, ep in enumerate(episodes):
        ok = np.nonzero((ep["expert"][:-1] >= 0) & (ep["expert"][1:] >= 0))[0]
        idx += [(e, int(t)) for t in ok]
    if not idx:
        raise ValueError("no labelled transitions (collect with a PID teacher: rfwm collect --controller pid-eps)")
    arr = np.asarray(idx, dtype=np.int64)
    return arr[:, 0], arr[:, 1]


def sample_batch(episodes: list[dict], ep_idx: np.ndarray, t_idx: np.ndarray, rng: np.random.Generator, batch: int):
    pick = rng.integers(0, len(ep_idx), size=batch)
    obs = np.stack([episodes[e]["obs"][t] for e, t in zip(ep_idx[pick], t_idx[pick])])
    nxt = np.stack([episodes[e]["obs"][t + 1] for e, t in zip(ep_idx[pick], t_idx[pick])])
    act = np.array([episodes[e]["prev_action"][t + 1] for e, t in zip(ep_idx[pick], t_idx[pick])])
    exp = np.array([episodes[e]["expert"][t] for e, t in zip(ep_idx[pick], t_idx[pick])])
    nexp = np.array([episodes[e]["expert"][t + 1] for e, t in zip(ep_idx[pick], t_idx[pick])])
    as_t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
    return (as_t(normalize(obs)), as_t(normalize(nxt)), as_t(act), as_t(exp), as_t(nexp))


class ViTPolicy:
    """Acting with the baseline: ``step(obs)`` with a delivered observation encodes it,
    ``step(None)`` predicts the tokens from the last ones and the last action."""

    def __init__(self, model: ViTBaseline):
        self.model = model.eval()
        self.reset()

    def reset(self) -> None:
        self.tokens = None
        self.last_action = 0

    @torch.no_grad()
    def step(self, obs: np.ndarray | None) -> int:
        m = self.model
        if obs is not None:
            self.tokens = m.encode(torch.from_numpy(normalize(obs[None])))
        elif self.tokens is not None:
            self.tokens = m.predict(self.tokens, torch.tensor([self.last_action]))
        if self.tokens is None:
            return self.last_action
        self.last_action = int(m.act_logits(self.tokens).argmax(-1))
        return self.last_action


def vit_state(model: ViTBaseline, meta: dict) -> dict:
    return {"format": VIT_FORMAT, "config": model.cfg.to_dict(), "state_dict": model.state_dict(), "meta": meta}


def load_vit(path) -> tuple[ViTBaseline, dict]:
    from rfwm.infra.checkpoints import checkpoint_errors, load_checkpoint

    ck = load_checkpoint(path, VIT_FORMAT, keys=("config", "state_dict", "meta"))
    with checkpoint_errors(path, VIT_FORMAT):
        model = ViTBaseline(ViTConfig(**ck["config"]))
        model.load_state_dict(ck["state_dict"])
        return model.eval(), ck["meta"]
