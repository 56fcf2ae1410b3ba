"""Progress reward and termination, eq. (reward_function) of the paper.

    r_t = r_step + (R_lap / N_cross) * n_t - R_fail * 1[failure at t]

``n_t`` counts virtual crossing markers passed for the first time (progress is the
unwrapped arc length along the centre line, so driving backwards or re-crossing earns
nothing). Failure: off the road, overturned, stationary too long, or cumulative reward
below a threshold. Completing the requested laps terminates without penalty.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfwm.sim_bridge.scene.road import Road


@dataclass(frozen=True)
class RewardConfig:
    """Defaults of the original system: -0.1 per step, 1000 per lap, 0.5 m off-road,
    15 stationary steps, cumulative reward threshold -300; the failure penalty is
    CarRacing's 100. ``grace_steps`` lets the robot start from rest."""

    step_penalty: float = -0.1
    lap_reward: float = 1000.0
    fail_penalty: float = 100.0
    off_road_m: float = 0.5
    stationary_steps: int = 15
    stationary_speed: float = 0.02
    grace_steps: int = 30
    min_total_reward: float = -300.0
    overturn_rad: float = 1.0


class ProgressTracker:
    """Per-episode state of the reward: progress, markers crossed, stationary counter."""

    def __init__(self, road: Road, marker_s: np.ndarray, laps: int, config: RewardConfig = RewardConfig()):
        self.road, self.cfg, self.laps = road, config, int(laps)
        self.marker_s = np.sort(np.asarray(marker_s, dtype=np.float64))
        self.n_markers = len(self.marker_s)
        self.reset(0.0)

    def reset(self, start_s: float) -> None:
        self.start_s = float(start_s)
        self.last_s = float(start_s)
        self.progress = 0.0
        self.max_progress = 0.0
        self.crossed = 0
        self.steps = 0
        self.still = 0
        self.total = 0.0
        # marker positions as distances ahead of the start, in (0, L]; a marker within 5 cm of
        # the start (either side) is the finish line, crossed after a full lap
        rel = np.mod(self.marker_s - self.start_s, self.road.length)
        self._rel = np.sort(np.where(rel < 0.05, rel + self.road.length, rel))

    def _count(self, distance: float) -> int:
        laps_done, rem = divmod(max(distance, 0.0), self.road.length)
        return int(laps_done) * self.n_markers + int(np.searchsorted(self._rel, rem, side="right"))

    @property
    def lap_completion(self) -> float:
        return min(self.crossed / (self.n_markers * self.laps), 1.0)

    def update(
        self, xy: np.ndarray, speed: float, tilt: float, holding: bool = False
    ) -> tuple[float, bool, str, float]:
        """Advance one step: returns (reward, terminated, reason, lateral offset [m]).
        ``holding``: the robot was told to stand still (a controller-side pause, e.g. while
        the resilience mechanism adapts), so standing still is not a failure then."""
        cfg = self.cfg
        self.steps += 1
        s, lateral = self.road.project(np.asarray(xy, dtype=np.float64))
        s, lateral = float(s), float(lateral)
        half = self.road.length / 2
        delta = (s - self.last_s + half) % self.road.length - half
        self.last_s = s
        self.progress += delta
        self.max_progress = max(self.max_progress, self.progress)
        now = min(self._count(self.max_progress), self.n_markers * self.laps)
        new = now - self.crossed
        self.crossed = now
        reward = cfg.step_penalty + cfg.lap_reward / self.n_markers * new
        moving = abs(speed) >= cfg.stationary_speed or self.steps <= cfg.grace_steps
        self.still = 0 if (moving or holding) else self.still + 1
        reason = ""
        if abs(lateral) > cfg.off_road_m:
            reason = "off_road"
        elif tilt > cfg.overturn_rad:
            reason = "overturned"
        elif self.still >= cfg.stationary_steps:
            reason = "stationary"
        elif self.total + reward < cfg.min_total_reward:
            reason = "reward_threshold"
        if reason:
            reward -= cfg.fail_penalty
        elif self.crossed >= self.n_markers * self.laps:
            reason = "lap_complete"
        self.total += reward
        return reward, bool(reason), reason, lateral
