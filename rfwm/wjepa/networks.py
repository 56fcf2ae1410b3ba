"""W-JEPA networks: wireless encoder E_w, latent predictor P, power head D (plain nn.Modules).

    c_t = E_w(q_t)                                    (B, latent)
    c_hat_{t+k|t} = P(c_hat_{t+k-1|t}, h_{t+k|t}, z_{t+k|t}),  c_hat_{t|t} = c_t
    p_hat_{t+k|t} = D(c_hat_{t+k|t})                  W, in [p_min, p_max]

(h, z) are the C-JEPA latents imagined from (h_t, z_t) with the controller's actions, i.e.
what the remote controller knows at time t; z is given as its categorical indices
(B, groups) and one-hot encoded here.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass(frozen=True)
class WJEPAConfig:
    input_shape: tuple = (771,)  # one q_t (features.feature_shapes)
    side_dim: int = 0  # side vector length (persistence images: site gains)
    kind: str = "csi"
    latent: int = 64  # c_t
    hidden: int = 256
    deter: int = 200  # C-JEPA h
    groups: int = 32  # C-JEPA z: groups x classes
    classes: int = 32
    cond: int = 128  # projection of (h, z)
    conditioned: bool = True  # False: the ablation without (h, z)
    horizon: int = 5  # H
    p_min_w: float = 0.005
    p_max_w: float = 1.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["input_shape"] = list(self.input_shape)
        return d

    @staticmethod
    def from_dict(d: dict) -> "WJEPAConfig":
        d = dict(d)
        d["input_shape"] = tuple(d["input_shape"])
        return WJEPAConfig(**d)


class Standardize(nn.Module):
    """(x - mean) / std with statistics fitted on the training set (buffers, saved)."""

    def __init__(self, shape: tuple):
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape))
        self.register_buffer("std", torch.ones(shape))

    def fit(self, x: torch.Tensor, dims: tuple[int, ...]) -> None:
        self.mean.copy_(x.mean(dim=dims, keepdim=True).reshape(self.mean.shape))
        self.std.copy_(x.std(dim=dims, keepdim=True).reshape(self.std.shape).clamp(min=1e-3))

    def forward(self, x):
        return (x - self.mean) / self.std


class WirelessEncoder(nn.Module):
    """q_t -> c_t: an MLP for the raw-CSI vector, a small CNN for spectrogram / persistence
    images (channels = sites, or sites x homology). Output is LayerNorm-ed (no affine), so
    the latent scale is fixed and the predictor cannot shrink it to nothing."""

    def __init__(self, cfg: WJEPAConfig):
        super().__init__()
        self.cfg = cfg
        shape = tuple(cfg.input_shape)
        self.image = len(shape) == 3
        if self.image:
            c, hgt, wid = shape
            self.norm = Standardize((1, c, 1, 1))
            self.body = nn.Sequential(
                nn.Conv2d(c, 32, 3, padding=1),
                nn.ELU(),
                nn.Conv2d(32, 64, 3, stride=2, padding=1),
                nn.ELU(),
                nn.Flatten(),
            )
            flat = 64 * ((hgt + 1) // 2) * ((wid + 1) // 2)
        else:
            self.norm = Standardize((1, shape[0]))
            self.body = nn.Sequential(nn.Linear(shape[0], cfg.hidden), nn.ELU())
            flat = cfg.hidden
        self.side_norm = Standardize((1, max(cfg.side_dim, 1)))
        self.head = nn.Sequential(
            nn.Linear(flat + cfg.side_dim, cfg.hidden), nn.ELU(), nn.Linear(cfg.hidden, cfg.latent)
        )

    def fit_normalization(self, x: torch.Tensor, side: torch.Tensor | None) -> None:
        self.norm.fit(x.reshape((x.shape[0],) + tuple(self.cfg.input_shape)), (0, 2, 3) if self.image else (0,))
        if side is not None and self.cfg.side_dim:
            self.side_norm.fit(side, (0,))

    def forward(self, x: torch.Tensor, side: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, *input_shape) [side (B, side_dim)] -> c (B, latent)."""
        x = x.reshape((x.shape[0],) + tuple(self.cfg.input_shape))
        f = self.body(self.norm(x))
        if self.cfg.side_dim:
            f = torch.cat([f, self.side_norm(side)], -1)
        return F.layer_norm(self.head(f), (self.cfg.latent,))


class LatentPredictor(nn.Module):
    """c_hat_{t+1} = LN(c + MLP([c, proj(h, z)])); without conditioning, (h, z) are ignored."""

    def __init__(self, cfg: WJEPAConfig):
        super().__init__()
        self.cfg = cfg
        self.cond = nn.Sequential(nn.Linear(cfg.deter + cfg.groups * cfg.classes, cfg.cond), nn.ELU())
        inp = cfg.latent + (cfg.cond if cfg.conditioned else 0)
        self.net = nn.Sequential(
            nn.Linear(inp, cfg.hidden),
            nn.ELU(),
            nn.Linear(cfg.hidden, cfg.hidden),
            nn.ELU(),
            nn.Linear(cfg.hidden, cfg.latent),
        )

    def condition(self, h: torch.Tensor, z_idx: torch.Tensor) -> torch.Tensor:
        """h (..., deter) float, z_idx (..., groups) int -> (..., cond)."""
        z = F.one_hot(z_idx.long(), self.cfg.classes).flatten(-2).to(h.dtype)
        return self.cond(torch.cat([h, z], -1))

    def forward(self, c: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        inp = torch.cat([c, cond], -1) if self.cfg.conditioned else c
        return F.layer_norm(c + self.net(inp), (self.cfg.latent,))


class PowerHead(nn.Module):
    """c -> p_hat [W], squashed into [p_min, p_max] (the range target powers are clipped to)."""

    def __init__(self, cfg: WJEPAConfig):
        super().__init__()
        self.cfg = cfg
        self.net = nn.Sequential(nn.Linear(cfg.latent, 128), nn.ELU(), nn.Linear(128, 1))

    def forward(self, c: torch.Tensor) -> torch.Tensor:
        lo, hi = self.cfg.p_min_w, self.cfg.p_max_w
        return lo + (hi - lo) * torch.sigmoid(self.net(c).squeeze(-1))


class WJEPA(nn.Module):
    """Online encoder, its EMA target copy, predictor and power head."""

    def __init__(self, cfg: WJEPAConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = WirelessEncoder(cfg)
        self.target_encoder = WirelessEncoder(cfg)
        self.target_encoder.load_state_dict(self.encoder.state_dict())
        for p in self.target_encoder.parameters():
            p.requires_grad_(False)
        self.predictor = LatentPredictor(cfg)
        self.power_head = PowerHead(cfg)

    def trainable_parameters(self):
        for m in (self.encoder, self.predictor, self.power_head):
            yield from m.parameters()

    @torch.no_grad()
    def update_target(self, decay: float) -> None:
        """EMA: target <- decay * target + (1 - decay) * online (buffers copied)."""
        for pt, po in zip(self.target_encoder.parameters(), self.encoder.parameters()):
            pt.mul_(decay).add_(po.detach(), alpha=1.0 - decay)
        for bt, bo in zip(self.target_encoder.buffers(), self.encoder.buffers()):
            bt.copy_(bo)

    def rollout(self, c0: torch.Tensor, h: torch.Tensor, z_idx: torch.Tensor) -> torch.Tensor:
        """c0 (B, latent), imagined h (B, K, deter), z_idx (B, K, groups) -> c_hat (B, K, latent), k = 1..K."""
        cond = self.predictor.condition(h, z_idx) if self.cfg.conditioned else None
        c, out = c0, []
        for k in range(h.shape[1]):
            c = self.predictor(c, None if cond is None else cond[:, k])
            out.append(c)
        return torch.stack(out, 1)

    def predict_power(
        self, x: torch.Tensor, side: torch.Tensor | None, h: torch.Tensor, z_idx: torch.Tensor
    ) -> torch.Tensor:
        """q_t and imagined latents -> p_hat (B, K+1) W for k = 0..K (k = 0: decoded c_t)."""
        c0 = self.encoder(x, side)
        c = torch.cat([c0[:, None], self.rollout(c0, h, z_idx)], 1)
        return self.power_head(c)
