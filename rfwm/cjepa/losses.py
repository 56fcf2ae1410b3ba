"""C-JEPA objectives: eq. (cjepa_loss) with KL balancing, the latent-prediction guard, and
the actor-critic losses on imagined trajectories (lambda-returns)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def categorical_kl(logp: torch.Tensor, logq: torch.Tensor) -> torch.Tensor:
    """KL(p || q) of G categoricals given log-probs (..., G, C), summed over groups -> (...)."""
    return (logp.exp() * (logp - logq)).sum(-1).sum(-1)


def kl_balanced(post: torch.Tensor, prior: torch.Tensor, balance: float, free_nats: float = 0.0) -> torch.Tensor:
    """mu * KL(sg(q) || p) + (1 - mu) * KL(q || sg(p)) per element (...): the prior is pulled
    towards the posterior faster than the posterior towards the prior (DreamerV2)."""
    lhs = categorical_kl(post.detach(), prior)
    rhs = categorical_kl(post, prior.detach())
    if free_nats > 0:
        lhs, rhs = lhs.clamp(min=free_nats), rhs.clamp(min=free_nats)
    return balance * lhs + (1 - balance) * rhs


def lambda_returns(rewards: torch.Tensor, values: torch.Tensor, discounts: torch.Tensor, lam: float) -> torch.Tensor:
    """TD(lambda) targets. ``rewards``, ``discounts`` (H, B): r_t and gamma_t for the step
    t -> t+1; ``values`` (H+1, B): v(s_0..s_H). R_t = r_t + gamma_t ((1 - lam) v_{t+1} + lam R_{t+1}),
    R_H = v_H. Returns (H, B)."""
    out = []
    nxt = values[-1]
    for t in reversed(range(rewards.shape[0])):
        nxt = rewards[t] + discounts[t] * ((1 - lam) * values[t + 1] + lam * nxt)
        out.append(nxt)
    return torch.stack(out[::-1])


def variance_hinge(x: torch.Tensor, target_std: float = 1.0) -> torch.Tensor:
    """VICReg-style guard: mean over dims of relu(target - std over the batch) for x (N, E)."""
    std = torch.sqrt(x.var(dim=0) + 1e-4)
    return F.relu(target_std - std).mean()
