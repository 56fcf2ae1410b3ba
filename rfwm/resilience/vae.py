"""The lightweight VAE that repairs locally obstructed observations (E8).

It works on the road mask of T_theta (64 x 64, 1 = road), the only content of the
CarRacing-style observation besides the car marker that T_theta redraws:
o_hat = T(Dec(Enc(mask)) > 0.5). Trained on nominal masks (the repository D_past, stored
packed in the checkpoint); on detection it is adapted online (eqs. replay_dataset,
vae_optimization) on a fraction r of D_past for E epochs, each stored mask degraded by the
occlusion estimated from the current frames as input and the clean mask as target, with
the standard VAE objective (Bernoulli reconstruction + KL to N(0, I)).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from rfwm.infra.errors import InputError


@dataclass(frozen=True)
class VAEConfig:
    size: int = 64
    latent: int = 32
    depth: int = 16
    beta: float = 1.0

    def to_dict(self) -> dict:
        return asdict(self)


class MaskVAE(nn.Module):
    """Conv VAE: mask (B, 1, 64, 64) float in [0, 1] -> (reconstruction logits, mu, logvar)."""

    def __init__(self, cfg: VAEConfig = VAEConfig()):
        super().__init__()
        if cfg.size != 64:
            raise ValueError(f"MaskVAE expects 64 x 64 masks, got size {cfg.size}")
        self.cfg = cfg
        d = cfg.depth
        self.enc = nn.Sequential(
            nn.Conv2d(1, d, 4, 2, 1),
            nn.ELU(),
            nn.Conv2d(d, 2 * d, 4, 2, 1),
            nn.ELU(),
            nn.Conv2d(2 * d, 4 * d, 4, 2, 1),
            nn.ELU(),
            nn.Conv2d(4 * d, 8 * d, 4, 2, 1),
            nn.ELU(),
        )  # -> 4x4
        self.to_stats = nn.Linear(8 * d * 16, 2 * cfg.latent)
        self.from_latent = nn.Linear(cfg.latent, 8 * d * 16)
        self.dec = nn.Sequential(
            nn.ConvTranspose2d(8 * d, 4 * d, 4, 2, 1),
            nn.ELU(),
            nn.ConvTranspose2d(4 * d, 2 * d, 4, 2, 1),
            nn.ELU(),
            nn.ConvTranspose2d(2 * d, d, 4, 2, 1),
            nn.ELU(),
            nn.ConvTranspose2d(d, 1, 4, 2, 1),
        )

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.to_stats(self.enc(x - 0.5).flatten(1)).chunk(2, -1)
        return mu, logvar.clamp(-10, 10)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return self.dec(self.from_latent(latent).reshape(-1, 8 * self.cfg.depth, 4, 4))

    def forward(self, x: torch.Tensor, sample: bool = True):
        mu, logvar = self.encode(x)
        latent = mu + torch.randn_like(mu) * (0.5 * logvar).exp() if sample else mu
        return self.decode(latent), mu, logvar

    @torch.no_grad()
    def repair(self, mask: np.ndarray) -> np.ndarray:
        """Boolean masks (..., 64, 64) -> the reconstructed masks (mean latent, > 0.5)."""
        m = np.asarray(mask, dtype=bool)
        x = torch.from_numpy(m.reshape((-1, 1) + m.shape[-2:]).astype(np.float32))
        logits, _, _ = self(x, sample=False)
        return (logits > 0).numpy().reshape(m.shape)


def vae_loss(model: MaskVAE, inputs: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """Negative ELBO per sample (nats): Bernoulli reconstruction of ``targets`` from
    ``inputs`` (B, 1, 64, 64) + beta * KL(q(latent | input) || N(0, I))."""
    logits, mu, logvar = model(inputs)
    rec = F.binary_cross_entropy_with_logits(logits, targets, reduction="none").flatten(1).sum(1)
    kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).sum(1)
    loss = (rec + model.cfg.beta * kl).mean()
    return loss, {"loss": loss.item(), "reconstruction": rec.mean().item(), "kl": kl.mean().item()}


def pack_masks(masks: np.ndarray) -> np.ndarray:
    """(N, 64, 64) bool -> (N, 512) uint8."""
    m = np.asarray(masks, dtype=bool)
    return np.packbits(m.reshape(m.shape[0], -1), axis=1)


def unpack_masks(packed: np.ndarray, size: int = 64) -> np.ndarray:
    p = np.asarray(packed, dtype=np.uint8)
    return np.unpackbits(p, axis=1, count=size * size).reshape(p.shape[0], size, size).astype(bool)


def fit_vae(
    model: MaskVAE,
    inputs: np.ndarray,
    targets: np.ndarray,
    epochs: int,
    seed: int,
    batch: int = 64,
    lr: float = 1e-3,
    on_epoch=None,
) -> list[dict]:
    """Train on boolean mask pairs (N, 64, 64) for ``epochs`` passes; returns per-epoch means."""
    if inputs.shape != targets.shape or inputs.ndim != 3 or len(inputs) == 0:
        raise InputError(f"expected matching non-empty (N, 64, 64) masks, got {inputs.shape} and {targets.shape}")
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    x = torch.from_numpy(np.asarray(inputs, np.float32))[:, None]
    y = torch.from_numpy(np.asarray(targets, np.float32))[:, None]
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    model.train()
    history = []
    for epoch in range(epochs):
        perm = torch.randperm(len(x), generator=g)
        sums, n = {}, 0
        for i in range(0, len(x), batch):
            idx = perm[i : i + batch]
            loss, parts = vae_loss(model, x[idx], y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v * len(idx)
            n += len(idx)
        history.append({k: v / n for k, v in sums.items()} | {"epoch": epoch + 1})
        if on_epoch is not None:
            on_epoch(history[-1])
    model.eval()
    return history


@torch.no_grad()
def reconstruction_error(model: MaskVAE, inputs: np.ndarray, targets: np.ndarray) -> float:
    """Mean fraction of pixels where the repaired input differs from the target."""
    return float(np.mean(model.repair(inputs) != np.asarray(targets, bool)))


def estimate_occlusion(
    recent_masks: np.ndarray, road_frequency: np.ndarray, min_frequency: float = 0.5, dilate: int = 1
) -> np.ndarray:
    """Pixels a lens obstruction hides, from the road masks (N, 64, 64) of the frames since
    the detection window began: non-road in every one of them although the road covers them
    in at least ``min_frequency`` of the nominal frames (``road_frequency`` (64, 64)), grown
    by ``dilate`` pixels. Obstructions over pixels that are nominally grass change nothing
    in the mask and need no repair."""
    m = np.asarray(recent_masks, dtype=bool)
    if m.ndim != 3 or m.shape[1:] != road_frequency.shape or len(m) == 0:
        raise InputError(f"expected (N, H, W) masks matching the frequency map {road_frequency.shape}, got {m.shape}")
    occ = (~m).all(axis=0) & (road_frequency >= min_frequency)
    if dilate > 0:
        from scipy.ndimage import binary_dilation

        occ = binary_dilation(occ, iterations=dilate)
    return occ


def adaptation_set(
    past_masks: np.ndarray, occlusion: np.ndarray, ratio: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. replay_dataset: D, a random subset of round(r |D_past|) (at least one) stored masks;
    returns (degraded inputs, clean targets): the occluded pixels read as non-road, as the
    mud does through T_theta."""
    if not 0 < ratio <= 1:
        raise InputError(f"adaptation ratio r must be in (0, 1], got {ratio}")
    n = max(1, int(round(ratio * len(past_masks))))
    idx = rng.choice(len(past_masks), size=n, replace=False)
    clean = np.asarray(past_masks[idx], dtype=bool)
    return clean & ~occlusion[None], clean


def vae_state(model: MaskVAE, past_packed: np.ndarray, meta: dict) -> dict:
    """What a VAE checkpoint holds (loadable with ``weights_only=True``)."""
    return {
        "format": "rfwm-vae/1",
        "config": model.cfg.to_dict(),
        "state_dict": model.state_dict(),
        "past_masks": torch.from_numpy(np.asarray(past_packed, np.uint8)),
        "meta": meta,
    }


def load_vae(path) -> tuple[MaskVAE, np.ndarray, dict]:
    """(model, D_past masks (N, 64, 64) bool, meta) from a ``rfwm train-vae`` checkpoint."""
    from rfwm.infra.checkpoints import checkpoint_errors, load_checkpoint

    ck = load_checkpoint(path, "rfwm-vae/1", keys=("config", "state_dict", "past_masks", "meta"))
    with checkpoint_errors(path, "rfwm-vae/1"):
        model = MaskVAE(VAEConfig(**ck["config"]))
        model.load_state_dict(ck["state_dict"])
        model.eval()
        return model, unpack_masks(ck["past_masks"].numpy(), model.cfg.size), ck["meta"]
