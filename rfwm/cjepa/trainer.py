"""C-JEPA training: world-model and behaviour updates, checkpoints (atomic, weights_only-safe).

One update samples (seq, batch) sequences from replay and
1. world model: eq. (cjepa_loss) = beta * KL-balanced(q || p) - log p(r | r_hat) - log p(tau | tau_hat),
   plus the latent-prediction guard jepa_scale * (||P(h_t, z_hat_t) - sg(E(o_t))||^2 +
   variance hinge on E(o_t)): the prior state must predict the next image's embedding, and
   the hinge keeps that embedding from collapsing to a constant (reconstruction-free);
2. bootstrapping: behaviour cloning of the PID teacher's actions on the replayed posterior
   states where labels exist (its gradient reaches the encoder and RSSM too, so the latents
   keep what steering needs);
3. behaviour, in imagination from (a subset of) the posterior states: lambda-returns with a
   slow critic, REINFORCE actor with entropy bonus.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from rfwm.cjepa.losses import kl_balanced, lambda_returns, variance_hinge
from rfwm.cjepa.networks import CJEPA, CJEPAConfig
from rfwm.experiments.cjepa import TrainCJEPASpec as _Spec
from rfwm.infra.checkpoints import checkpoint_errors
from rfwm.infra.checkpoints import load_checkpoint as _load_checkpoint
from rfwm.observation import normalize

CHECKPOINT_FORMAT = "rfwm-cjepa/1"


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; those ``rfwm train-cjepa`` exposes default to its spec's."""

    batch: int = _Spec.batch
    seq: int = _Spec.seq
    horizon: int = 15
    gamma: float = 0.99
    lam: float = 0.95
    entropy: float = 1e-3
    wm_lr: float = 6e-4
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    grad_clip: float = 100.0
    slow_critic_every: int = 100
    reward_scale: float = 0.02  # 1 / (R_lap / N_cross): one marker = 1
    bc_scale: float = 1.0
    pg_scale: float = 1.0
    imag_starts: int = 128  # imagined trajectories per update
    skip_bc_steps: int = _Spec.skip_bc  # K > 0: also clone the teacher on prior states imagined 1..K steps
    skip_bc_scale: float = 1.0  #   ahead with the actions taken (robustness to skipped uplinks)


def batch_to_tensors(batch: dict[str, np.ndarray], actions: int) -> dict[str, torch.Tensor]:
    obs = torch.from_numpy(normalize(batch["obs"]))  # (T, B, 3, 64, 64)
    prev = torch.from_numpy(batch["prev_action"])
    prev_onehot = F.one_hot(prev.clamp(min=0), actions).float() * (prev >= 0).unsqueeze(-1).float()
    return {
        "obs": obs,
        "prev_action": prev_onehot,
        "reward": torch.from_numpy(batch["reward"]),
        "terminal": torch.from_numpy(batch["terminal"]).float(),
        "first": torch.from_numpy(batch["first"]),
        "expert": torch.from_numpy(batch["expert"]),
    }


class Trainer:
    def __init__(self, model: CJEPA, cfg: TrainConfig = TrainConfig()):
        self.model, self.cfg = model, cfg
        self.wm_opt = torch.optim.Adam(list(model.world_model_parameters()), lr=cfg.wm_lr, eps=1e-5)
        self.actor_opt = torch.optim.Adam(model.actor.parameters(), lr=cfg.actor_lr, eps=1e-5)
        self.critic_opt = torch.optim.Adam(model.critic.parameters(), lr=cfg.critic_lr, eps=1e-5)
        self.updates = 0

    def world_model_loss(self, b: dict[str, torch.Tensor]):
        m, c = self.model, self.model.cfg
        embed = m.encoder(b["obs"])  # (T, B, E)
        h, z, prior, post = m.rssm.observe(embed, b["prev_action"], b["first"])
        feat = m.features(h, z)
        kl = kl_balanced(post, prior, c.kl_balance, c.free_nats).mean()
        reward_nll = 0.5 * (m.reward_head(feat).squeeze(-1) - b["reward"] * self.cfg.reward_scale).pow(2).mean()
        term_nll = F.binary_cross_entropy_with_logits(m.terminal_head(feat).squeeze(-1), b["terminal"])
        loss = c.kl_scale * kl + reward_nll + term_nll
        jepa = torch.zeros(())
        if c.jepa_scale > 0:
            # stop-gradient targets (BYOL/JEPA style): the prior state predicts the embedding of
            # the image about to arrive, the posterior state the one it has seen; the hinge keeps
            # the embedding from collapsing to a constant
            normed = F.layer_norm(embed, embed.shape[-1:])  # scale-free targets: no drift to huge norms
            target = normed.detach()
            z_prior = m.rssm.sample(prior)
            pred_prior = m.predictor(m.features(h, z_prior))
            pred_post = m.predictor(feat)
            jepa = (
                (pred_prior - target).pow(2).mean()
                + (pred_post - target).pow(2).mean()
                + variance_hinge(normed.reshape(-1, normed.shape[-1]), 0.5)
            )
            loss = loss + c.jepa_scale * jepa
        labels = b["expert"].reshape(-1)
        has = labels >= 0
        bc = torch.zeros(())
        bc_acc = float("nan")
        if self.cfg.bc_scale > 0 and bool(has.any()):
            # bootstrapping: cloning the teacher on the posterior states also shapes the representation
            logits = m.actor(feat.reshape(-1, feat.shape[-1])[has])
            bc = F.cross_entropy(logits, labels[has])
            bc_acc = float((logits.argmax(-1) == labels[has]).float().mean())
            loss = loss + self.cfg.bc_scale * bc
        metrics = {
            "kl": kl.item(),
            "reward_nll": reward_nll.item(),
            "terminal_nll": term_nll.item(),
            "jepa": float(jepa.detach()),
            "bc": float(bc.detach()),
            "bc_accuracy": bc_acc,
        }
        if self.cfg.skip_bc_steps > 0:
            skip_bc, skip_acc = self.skipped_uplink_bc(h, z, b)
            loss = loss + self.cfg.skip_bc_scale * skip_bc
            metrics.update({"skip_bc": float(skip_bc.detach()), "skip_bc_accuracy": skip_acc})
        metrics["wm_loss"] = loss.item()
        return loss, (h.detach(), z.detach()), metrics

    def skipped_uplink_bc(self, h: torch.Tensor, z: torch.Tensor, b: dict[str, torch.Tensor]):
        """Cross-entropy to the teacher on the states the controller has while uplinks are
        skipped: from every posterior state (h_t, z_t), k = 1..K steps of the prior with the
        actions taken, labelled with the teacher's action at t+k (pairs that cross an
        episode start are left out). Gradients reach the actor and the RSSM's prior path."""
        m, K = self.model, self.cfg.skip_bc_steps
        T = h.shape[0]
        labels, first, prev = b["expert"], b["first"], b["prev_action"]
        hh, zz = h[:-1], z[:-1]  # states at t = 0..T-2
        valid = torch.ones(hh.shape[:2], dtype=torch.bool)
        losses, correct, count = [], 0.0, 0
        for k in range(1, min(K, T - 1) + 1):
            n = T - k  # starts t = 0..T-1-k
            hh, zz, valid = hh[:n], zz[:n], valid[:n]
            valid = valid & ~first[k : k + n] & (labels[k : k + n] >= 0)
            hh = m.rssm.step_deter(hh, zz, prev[k : k + n])  # prev_action[t+k] = a_{t+k-1}
            zz = m.rssm.sample(m.rssm.prior(hh), deterministic=True)
            if bool(valid.any()):
                logits = m.actor(m.features(hh, zz)[valid])
                y = labels[k : k + n][valid]
                losses.append(F.cross_entropy(logits, y, reduction="sum"))
                correct += float((logits.argmax(-1) == y).float().sum())
                count += int(y.numel())
        if not count:
            return torch.zeros(()), float("nan")
        return torch.stack(losses).sum() / count, correct / count

    def behaviour_loss(self, h: torch.Tensor, z: torch.Tensor):
        m, cfg = self.model, self.cfg
        T, B = h.shape[:2]
        h_all, z_all = h.reshape(T * B, -1), z.reshape(T * B, -1)
        starts = torch.randperm(T * B)[: cfg.imag_starts]  # a subset of posterior states (CPU budget)
        h0, z0 = h_all[starts], z_all[starts]
        feats, logps, ents = [m.features(h0, z0)], [], []
        hh, zz = h0, z0
        for _ in range(cfg.horizon):
            dist = m.policy(feats[-1].detach())
            a = dist.sample()
            logps.append(dist.log_prob(a))
            ents.append(dist.entropy())
            with torch.no_grad():
                hh = m.rssm.step_deter(hh, zz, F.one_hot(a, m.cfg.actions).float())
                zz = m.rssm.sample(m.rssm.prior(hh))
            feats.append(m.features(hh, zz))
        feats_t = torch.stack(feats)  # (H+1, N, F)
        with torch.no_grad():
            rewards = m.reward_head(feats_t[1:]).squeeze(-1)
            cont = 1 - torch.sigmoid(m.terminal_head(feats_t[1:]).squeeze(-1))
            discounts = cfg.gamma * cont
            slow_values = m.slow_critic(feats_t).squeeze(-1)
            returns = lambda_returns(rewards, slow_values, discounts, cfg.lam)  # (H, N)
            weights = torch.cumprod(torch.cat([torch.ones_like(discounts[:1]), discounts[:-1]]), 0)
        values = m.critic(feats_t[:-1].detach()).squeeze(-1)
        critic_loss = (0.5 * (values - returns).pow(2) * weights).mean()
        adv = (returns - values).detach()
        logp, ent = torch.stack(logps), torch.stack(ents)
        pg = -(weights * (logp * adv + cfg.entropy * ent)).mean()
        actor_loss = cfg.pg_scale * pg
        metrics = {
            "actor_pg": pg.item(),
            "critic": critic_loss.item(),
            "entropy": ent.mean().item(),
            "imag_return": returns[0].mean().item(),
        }
        return actor_loss, critic_loss, metrics

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        m, cfg = self.model, self.cfg
        m.train()
        b = batch_to_tensors(batch, m.cfg.actions)
        for opt in (self.wm_opt, self.actor_opt, self.critic_opt):
            opt.zero_grad(set_to_none=True)
        wm_loss, (h, z), metrics = self.world_model_loss(b)
        wm_loss.backward()  # world model (+ the actor's BC gradient)
        torch.nn.utils.clip_grad_norm_(list(m.world_model_parameters()), cfg.grad_clip)
        self.wm_opt.step()
        actor_loss, critic_loss, bm = self.behaviour_loss(h, z)
        (actor_loss + critic_loss).backward()  # adds the imagination policy gradient to the actor
        torch.nn.utils.clip_grad_norm_(m.actor.parameters(), cfg.grad_clip)
        torch.nn.utils.clip_grad_norm_(m.critic.parameters(), cfg.grad_clip)
        self.actor_opt.step()
        self.critic_opt.step()
        self.updates += 1
        if self.updates % cfg.slow_critic_every == 0:
            m.update_slow_critic()
        metrics.update(bm)
        return metrics

    # -- checkpoints -------------------------------------------------------------------------
    def state(self, extra: dict | None = None) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "model_config": dataclasses.asdict(self.model.cfg),
            "train_config": dataclasses.asdict(self.cfg),
            "model": self.model.state_dict(),
            "wm_opt": self.wm_opt.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "updates": self.updates,
            "torch_rng": torch.get_rng_state(),
            "extra": extra or {},
        }

    def load_state(self, st: dict) -> dict:
        self.model.load_state_dict(st["model"])
        self.wm_opt.load_state_dict(st["wm_opt"])
        self.actor_opt.load_state_dict(st["actor_opt"])
        self.critic_opt.load_state_dict(st["critic_opt"])
        self.updates = int(st["updates"])
        torch.set_rng_state(st["torch_rng"])
        return st.get("extra", {})


def load_checkpoint(path: str | Path) -> dict:
    return _load_checkpoint(path, CHECKPOINT_FORMAT)


def model_from_checkpoint(path: str | Path) -> tuple[CJEPA, dict]:
    st = _load_checkpoint(path, CHECKPOINT_FORMAT, keys=("model_config", "model"))
    with checkpoint_errors(path, CHECKPOINT_FORMAT):
        model = CJEPA(CJEPAConfig(**st["model_config"]))
        model.load_state_dict(st["model"])
        model.eval()
        return model, st
