"""Running a trained C-JEPA: online filtering and acting, per-step latents, imagination."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from rfwm.observation import normalize

from .networks import CJEPA


class CJEPAAgent:
    """Keeps (h_t, z_t) across steps. ``observe(obs)`` folds in the image seen after the
    previous action; ``act()`` picks a_t; ``imagine_step()`` advances on the prior when
    no observation arrives (a skipped uplink)."""

    def __init__(self, model: CJEPA, deterministic: bool = True):
        self.model, self.deterministic = model.eval(), deterministic
        self.reset()

    def reset(self) -> None:
        self.h, self.z = self.model.rssm.initial(1)
        self.prev_action = torch.zeros(1, self.model.cfg.actions)
        self.first = True

    @torch.no_grad()
    def observe(self, obs: np.ndarray) -> None:
        m = self.model
        x = m.encoder(torch.from_numpy(normalize(obs[None])))
        if self.first:
            self.h, self.z = m.rssm.initial(1)
            self.prev_action.zero_()
        self.h = m.rssm.step_deter(self.h, self.z, self.prev_action)
        self.z = m.rssm.sample(m.rssm.posterior(self.h, x), self.deterministic)
        self.first = False

    @torch.no_grad()
    def imagine_step(self) -> None:
        m = self.model
        self.h = m.rssm.step_deter(self.h, self.z, self.prev_action)
        self.z = m.rssm.sample(m.rssm.prior(self.h), self.deterministic)
        self.first = False

    @torch.no_grad()
    def act(self) -> int:
        dist = self.model.policy(self.model.features(self.h, self.z))
        a = int(dist.probs.argmax(-1)) if self.deterministic else int(dist.sample())
        self.prev_action = F.one_hot(torch.tensor([a]), self.model.cfg.actions).float()
        return a

    @property
    def latents(self) -> tuple[np.ndarray, np.ndarray]:
        return self.h[0].numpy().copy(), self.z[0].numpy().copy()


class CJEPAPolicy:
    """Adapter for :func:`sim_bridge.rollout.run_episode`: observe the image, then act."""

    def __init__(self, model: CJEPA, deterministic: bool = True):
        self.agent = CJEPAAgent(model, deterministic)

    def reset(self) -> None:
        self.agent.reset()

    def act(self, obs: np.ndarray, info: dict) -> int:
        self.agent.observe(obs)
        return self.agent.act()


@torch.no_grad()
def episode_latents(model: CJEPA, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Posterior latents for every observation of an episode: ``obs`` (T+1, 64, 64, 3),
    ``actions`` (T,) -> h (T+1, D), z (T+1, S) float32 (deterministic posterior samples)."""
    model.eval()
    x = model.encoder(torch.from_numpy(normalize(obs)))[:, None]                 # (T+1, 1, E)
    prev = np.concatenate([[-1], np.asarray(actions, dtype=np.int64)])
    prev_t = torch.from_numpy(prev)
    onehot = F.one_hot(prev_t.clamp(min=0), model.cfg.actions).float() * (prev_t >= 0).unsqueeze(-1).float()
    first = torch.zeros(len(prev), 1, dtype=torch.bool)
    first[0] = True
    h, z, _, _ = model.rssm.observe(x, onehot[:, None], first, deterministic=True)
    return h[:, 0].numpy(), z[:, 0].numpy()


@torch.no_grad()
def imagine(model: CJEPA, h: np.ndarray, z: np.ndarray, actions: np.ndarray,
            deterministic: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """k-step open-loop imagination: from (h_t, z_t) (D,), (S,) and actions a_t..a_{t+K-1}
    (K,) -> h, z (K, D), (K, S): the prior states z_hat_{t+k|t}, k = 1..K."""
    a = F.one_hot(torch.as_tensor(np.asarray(actions, dtype=np.int64)), model.cfg.actions).float()[:, None]
    hs, zs = model.rssm.imagine(torch.as_tensor(h)[None], torch.as_tensor(z)[None], a, deterministic)
    return hs[:, 0].numpy(), zs[:, 0].numpy()
