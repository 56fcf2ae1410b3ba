"""Random exploration for data collection: discrete actions held for a random number of steps."""

from __future__ import annotations

import numpy as np


class RandomController:
    """Random discrete actions held for a random number of steps (exploration data)."""

    def __init__(self, rng: np.random.Generator, p_accelerate: float = 0.4, hold: tuple[int, int] = (2, 8)):
        self.rng, self.p_acc, self.hold = rng, p_accelerate, hold
        self.reset()

    def reset(self) -> None:
        self.action, self.left = 0, 0

    def act(self, _rgb=None) -> int:
        if self.left <= 0:
            p = np.array([0.1, 0.25, 0.25, self.p_acc, 0.0])
            p[4] = max(0.0, 1 - p[:4].sum())
            self.action = int(self.rng.choice(5, p=p / p.sum()))
            self.left = int(self.rng.integers(self.hold[0], self.hold[1] + 1))
        self.left -= 1
        return self.action
