"""DQN baseline on the same observations (CarRacing-style 64x64 images, 4-frame stack) and
the same 5 actions, bootstrapped from the same PID-teacher episodes as C-JEPA.

Loss (DQfD-style): double-DQN one-step TD (Huber) towards r/50 + gamma * (1 - terminal) *
Q_target(s', argmax_a Q(s', a)) plus, where the teacher's label a_E exists, the large
margin term max_a [Q(s, a) + m * 1(a != a_E)] - Q(s, a_E).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rfwm.cjepa.networks import conv_stack
from rfwm.observation import normalize

DQN_FORMAT = "rfwm-dqn/1"


@dataclass(frozen=True)
class DQNConfig:
    frames: int = 4
    depth: int = 16
    hidden: int = 256
    actions: int = 5
    gamma: float = 0.99
    lr: float = 3e-4
    batch: int = 64
    target_every: int = 500
    margin: float = 0.8
    expert_scale: float = 1.0
    reward_scale: float = 0.02
    grad_clip: float = 10.0


class QNetwork(nn.Module):
    """(B, 3*frames, 64, 64) in [-0.5, 0.5] -> Q-values (B, actions)."""

    def __init__(self, cfg: DQNConfig):
        super().__init__()
        self.net = nn.Sequential(
            *conv_stack(3 * cfg.frames, cfg.depth),
            nn.Flatten(),  # flat: same state_dict keys as shipped
            nn.Linear(8 * cfg.depth * 16, cfg.hidden),
            nn.ELU(),
            nn.Linear(cfg.hidden, cfg.actions),
        )

    def forward(self, x):
        return self.net(x)


def stack_frames(obs: np.ndarray, t: np.ndarray, frames: int) -> np.ndarray:
    """Frame stacks for indices ``t`` (N,) of an episode's ``obs`` (T+1, 64, 64, 3) ->
    (N, 3*frames, 64, 64) float32; frames before the start repeat the first one."""
    idx = np.clip(t[:, None] - np.arange(frames - 1, -1, -1)[None], 0, None)  # (N, frames)
    x = normalize(obs[idx])  # (N, frames, 3, 64, 64)
    return x.reshape(len(t), 3 * frames, *x.shape[-2:])


class TransitionSampler:
    """Uniform transitions (s_t, a_t, r_t, s_{t+1}, terminal, expert) from aligned episodes
    (see :mod:`rfwm.cjepa.replay`)."""

    def __init__(self, episodes: list[dict], frames: int):
        self.episodes, self.frames = episodes, frames
        self.lengths = np.array([len(e["obs"]) - 1 for e in episodes])

    def add(self, ep: dict) -> None:
        self.episodes.append(ep)
        self.lengths = np.append(self.lengths, len(ep["obs"]) - 1)

    def sample(self, rng: np.random.Generator, batch: int) -> dict[str, torch.Tensor]:
        which = rng.choice(len(self.episodes), size=batch, p=self.lengths / self.lengths.sum())
        s, s2, a, r, term, exp = [], [], [], [], [], []
        for e_i in np.unique(which):
            ep = self.episodes[e_i]
            n = int(np.sum(which == e_i))
            t = rng.integers(0, len(ep["obs"]) - 1, size=n)
            s.append(stack_frames(ep["obs"], t, self.frames))
            s2.append(stack_frames(ep["obs"], t + 1, self.frames))
            a.append(ep["prev_action"][t + 1])
            r.append(ep["reward"][t + 1])
            term.append(ep["terminal"][t + 1])
            exp.append(ep["expert"][t])
        cat = np.concatenate
        return {
            "s": torch.from_numpy(cat(s)),
            "s2": torch.from_numpy(cat(s2)),
            "a": torch.from_numpy(cat(a)),
            "r": torch.from_numpy(cat(r)),
            "terminal": torch.from_numpy(cat(term)).float(),
            "expert": torch.from_numpy(cat(exp)),
        }


class DQNTrainer:
    def __init__(self, cfg: DQNConfig = DQNConfig()):
        self.cfg = cfg
        self.q = QNetwork(cfg)
        self.target = QNetwork(cfg)
        self.target.load_state_dict(self.q.state_dict())
        self.target.requires_grad_(False)
        self.opt = torch.optim.Adam(self.q.parameters(), lr=cfg.lr, eps=1e-5)
        self.updates = 0

    def loss(self, b: dict[str, torch.Tensor]):
        cfg = self.cfg
        q = self.q(b["s"])
        q_a = q.gather(1, b["a"].unsqueeze(1)).squeeze(1)
        with torch.no_grad():
            best = self.q(b["s2"]).argmax(1, keepdim=True)
            target = b["r"] * cfg.reward_scale + cfg.gamma * (1 - b["terminal"]) * self.target(b["s2"]).gather(
                1, best
            ).squeeze(1)
        td = F.smooth_l1_loss(q_a, target)
        has = b["expert"] >= 0
        margin = torch.zeros(())
        acc = float("nan")
        if bool(has.any()):
            qe = q[has]
            ae = b["expert"][has]
            penalty = torch.full_like(qe, cfg.margin).scatter(1, ae.unsqueeze(1), 0.0)
            margin = ((qe + penalty).max(1).values - qe.gather(1, ae.unsqueeze(1)).squeeze(1)).mean()
            acc = float((qe.argmax(1) == ae).float().mean())
        return td + cfg.expert_scale * margin, {
            "td": td.item(),
            "margin": float(margin.detach()),
            "expert_accuracy": acc,
        }

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        self.q.train()
        loss, metrics = self.loss(batch)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.q.parameters(), self.cfg.grad_clip)
        self.opt.step()
        self.updates += 1
        if self.updates % self.cfg.target_every == 0:
            self.target.load_state_dict(self.q.state_dict())
        return metrics

    def state(self, extra: dict | None = None) -> dict:
        return {
            "format": DQN_FORMAT,
            "config": dataclasses.asdict(self.cfg),
            "q": self.q.state_dict(),
            "target": self.target.state_dict(),
            "opt": self.opt.state_dict(),
            "updates": self.updates,
            "torch_rng": torch.get_rng_state(),
            "extra": extra or {},
        }

    def load_state(self, st: dict) -> dict:
        self.q.load_state_dict(st["q"])
        self.target.load_state_dict(st["target"])
        self.opt.load_state_dict(st["opt"])
        self.updates = int(st["updates"])
        torch.set_rng_state(st["torch_rng"])
        return st.get("extra", {})


class DQNPolicy:
    """Greedy policy with its own frame stack, for :func:`rfwm.sim_bridge.robot.rollout.run_episode`."""

    def __init__(self, q: QNetwork, frames: int):
        self.q, self.frames = q.eval(), frames
        self.reset()

    def reset(self) -> None:
        self.history: list[np.ndarray] = []

    @torch.no_grad()
    def act(self, obs: np.ndarray, info: dict) -> int:
        self.history = (self.history + [obs])[-self.frames :]
        stack = np.stack(self.history)
        x = stack_frames(stack, np.array([len(stack) - 1]), self.frames)
        return int(self.q(torch.from_numpy(x)).argmax(1))


def load_dqn(path) -> tuple[QNetwork, DQNConfig]:
    from rfwm.infra.checkpoints import checkpoint_errors, load_checkpoint

    st = load_checkpoint(path, DQN_FORMAT, keys=("config", "q"))
    with checkpoint_errors(path, DQN_FORMAT):
        cfg = DQNConfig(**st["config"])
        q = QNetwork(cfg)
        q.load_state_dict(st["q"])
        return q.eval(), cfg
