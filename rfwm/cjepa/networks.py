"""C-JEPA networks: image encoder, RSSM with discrete latents, heads, actor and critic.

Shapes: images (B, 3, 64, 64) float in [-0.5, 0.5]; embeddings x (B, E); deterministic
state h (B, D); stochastic state z (B, G*C) = G one-hot categoricals of C classes,
flattened; actions one-hot (B, A). Sequences put time first: (T, B, ...).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class CJEPAConfig:
    """Sizes (scaled down from DreamerV2 for a 2-core CPU) and loss constants (paper table)."""

    depth: int = 16  # encoder channels: depth, 2d, 4d, 8d
    embed: int = 256
    deter: int = 200
    hidden: int = 200
    groups: int = 32  # z: 32 categoricals ...
    classes: int = 32  # ... of 32 classes
    actions: int = 5
    kl_scale: float = 0.5  # beta
    kl_balance: float = 0.8  # mu
    free_nats: float = 3.0  # free bits: without a pixel decoder the KL would collapse q onto p
    jepa_scale: float = 1.0  # latent-prediction guard against collapse (0: the paper's loss only)
    unimix: float = 0.01  # uniform mix in the categorical logits (numerical floor)

    @property
    def stoch(self) -> int:
        return self.groups * self.classes

    @property
    def feat(self) -> int:
        return self.deter + self.stoch


def conv_stack(in_channels: int, depth: int) -> nn.Sequential:
    """Four stride-2 4x4 convolutions: (B, in, 64, 64) -> (B, 8*depth, 4, 4)."""
    d = depth
    return nn.Sequential(
        nn.Conv2d(in_channels, d, 4, 2, 1),
        nn.ELU(),  # 32
        nn.Conv2d(d, 2 * d, 4, 2, 1),
        nn.ELU(),  # 16
        nn.Conv2d(2 * d, 4 * d, 4, 2, 1),
        nn.ELU(),  # 8
        nn.Conv2d(4 * d, 8 * d, 4, 2, 1),
        nn.ELU(),  # 4
    )


class Encoder(nn.Module):
    """Conv encoder E(o_t): (B, 3, 64, 64) -> (B, embed)."""

    def __init__(self, cfg: CJEPAConfig):
        super().__init__()
        self.convs = conv_stack(3, cfg.depth)
        self.out = nn.Linear(8 * cfg.depth * 16, cfg.embed)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        lead = img.shape[:-3]
        x = self.convs(img.reshape((-1,) + img.shape[-3:]))
        return self.out(x.flatten(1)).reshape(lead + (-1,))


class LayerNormGRUCell(nn.Module):
    """GRU cell with LayerNorm on the gate pre-activations (DreamerV2's variant)."""

    def __init__(self, inp: int, size: int):
        super().__init__()
        self.lin = nn.Linear(inp + size, 3 * size, bias=False)
        self.norm = nn.LayerNorm(3 * size)
        self.size = size

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        parts = self.norm(self.lin(torch.cat([x, h], -1)))
        reset, cand, update = parts.split(self.size, -1)
        reset = torch.sigmoid(reset)
        cand = torch.tanh(reset * cand)
        update = torch.sigmoid(update - 1)
        return update * cand + (1 - update) * h


def mlp(inp: int, hidden: int, out: int, layers: int = 2) -> nn.Sequential:
    mods, d = [], inp
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.LayerNorm(hidden), nn.ELU()]
        d = hidden
    mods.append(nn.Linear(d, out))
    return nn.Sequential(*mods)


class RSSM(nn.Module):
    """h_t = f(h_{t-1}, a_{t-1}, z_{t-1}); prior p(z_t | h_t); posterior q(z_t | h_t, x_t)."""

    def __init__(self, cfg: CJEPAConfig):
        super().__init__()
        self.cfg = cfg
        self.inp = nn.Sequential(nn.Linear(cfg.stoch + cfg.actions, cfg.hidden), nn.LayerNorm(cfg.hidden), nn.ELU())
        self.cell = LayerNormGRUCell(cfg.hidden, cfg.deter)
        self.prior_net = mlp(cfg.deter, cfg.hidden, cfg.stoch, layers=1)
        self.post_net = mlp(cfg.deter + cfg.embed, cfg.hidden, cfg.stoch, layers=1)

    def initial(self, batch: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.zeros(batch, self.cfg.deter, device=device), torch.zeros(batch, self.cfg.stoch, device=device))

    def _logits(self, raw: torch.Tensor) -> torch.Tensor:
        """(B, G*C) -> (B, G, C) log-probabilities with a uniform floor."""
        c = self.cfg
        probs = F.softmax(raw.reshape(raw.shape[:-1] + (c.groups, c.classes)), -1)
        probs = (1 - c.unimix) * probs + c.unimix / c.classes
        return torch.log(probs)

    def sample(self, logits: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Straight-through one-hot sample (B, G, C) -> (B, G*C)."""
        if deterministic:
            idx = logits.argmax(-1)
        else:
            idx = torch.distributions.Categorical(logits=logits).sample()
        onehot = F.one_hot(idx, self.cfg.classes).to(logits.dtype)
        probs = logits.exp()
        return (onehot + probs - probs.detach()).flatten(-2)

    def step_deter(self, h, z, action_onehot):
        return self.cell(self.inp(torch.cat([z, action_onehot], -1)), h)

    def prior(self, h):
        return self._logits(self.prior_net(h))

    def posterior(self, h, x):
        return self._logits(self.post_net(torch.cat([h, x], -1)))

    def observe(
        self,
        embeds: torch.Tensor,
        actions: torch.Tensor,
        firsts: torch.Tensor,
        state: tuple[torch.Tensor, torch.Tensor] | None = None,
        deterministic: bool = False,
    ):
        """Filter a sequence. ``embeds`` (T, B, E); ``actions`` (T, B, A) = a_{t-1} (zero at a
        reset); ``firsts`` (T, B) marks episode starts (state reset there).
        Returns h (T, B, D), z (T, B, S), prior and posterior logits (T, B, G, C)."""
        T, B = embeds.shape[:2]
        h, z = state if state is not None else self.initial(B, embeds.device)
        hs, zs, priors, posts = [], [], [], []
        for t in range(T):
            keep = (1.0 - firsts[t].float()).unsqueeze(-1)
            h, z = h * keep, z * keep
            h = self.step_deter(h, z, actions[t] * keep)
            prior = self.prior(h)
            post = self.posterior(h, embeds[t])
            z = self.sample(post, deterministic)
            hs.append(h)
            zs.append(z)
            priors.append(prior)
            posts.append(post)
        return torch.stack(hs), torch.stack(zs), torch.stack(priors), torch.stack(posts)

    def imagine(self, h, z, actions: torch.Tensor, deterministic: bool = False):
        """Open-loop prior rollout for given actions (K, B, A) from (h, z): returns h, z (K, B, ...)."""
        hs, zs = [], []
        for k in range(actions.shape[0]):
            h = self.step_deter(h, z, actions[k])
            z = self.sample(self.prior(h), deterministic)
            hs.append(h)
            zs.append(z)
        return torch.stack(hs), torch.stack(zs)


class CJEPA(nn.Module):
    """World model + behaviour: encoder, RSSM, reward/terminal heads, latent predictor,
    actor, critic and the slow (target) critic."""

    def __init__(self, cfg: CJEPAConfig = CJEPAConfig()):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.rssm = RSSM(cfg)
        self.reward_head = mlp(cfg.feat, cfg.hidden, 1)
        self.terminal_head = mlp(cfg.feat, cfg.hidden, 1)
        self.predictor = mlp(cfg.feat, cfg.hidden, cfg.embed, layers=1)  # JEPA: predicts the target embedding
        self.actor = mlp(cfg.feat, cfg.hidden, cfg.actions)
        self.critic = mlp(cfg.feat, cfg.hidden, 1)
        self.slow_critic = mlp(cfg.feat, cfg.hidden, 1)
        self.slow_critic.load_state_dict(self.critic.state_dict())
        for p in self.slow_critic.parameters():
            p.requires_grad_(False)

    @staticmethod
    def features(h: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.cat([h, z], -1)

    def world_model_parameters(self):
        for m in (self.encoder, self.rssm, self.reward_head, self.terminal_head, self.predictor):
            yield from m.parameters()

    @torch.no_grad()
    def update_slow_critic(self) -> None:
        self.slow_critic.load_state_dict(self.critic.state_dict())

    def policy(self, feat: torch.Tensor) -> torch.distributions.Categorical:
        return torch.distributions.Categorical(logits=self.actor(feat))
