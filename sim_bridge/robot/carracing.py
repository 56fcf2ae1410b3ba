"""Gym ``CarRacing-v3`` as the pretraining domain of C-JEPA (paper Sec. III-F).

C-JEPA never sees raw pixels of either world: the robot's camera goes through T_theta
(:mod:`rfwm.observation`) and CarRacing's frames through :func:`carracing_transform`, and both
land in the same 64x64 image space (road gray, grass green, the red car marker at the bottom
centre). A network trained here therefore runs unchanged on the robot.

:func:`carracing_transform` crops the 32x32 patch of the 96x96 state frame that has the car
at its bottom centre (the road is then ~62 % of the width, as in the robot's view), takes the
road (gray asphalt, white kerbs) and upsamples the mask 2x. :class:`CarRacingDomain` wraps
the gymnasium env with the robot's discrete actions (0 coast, 1 steer right, 2 steer left,
3 accelerate, 4 brake; CarRacing's codes move its view the same way), an action repeat of 2
(40 ms per step, close to the robot's 35 ms) and an off-road termination like the robot's.
:class:`CarRacingTeacher` is its lane-following teacher (the PID teacher's counterpart:
it steers on the mask's road centre offsets and accelerates up to a speed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfwm.baselines.pid import road_offsets
from rfwm.observation import render_mask

CROP_ROWS = slice(45, 77)  # 96x96 state frame: the car spans rows 67-76, cols 46-49
CROP_COLS = slice(32, 64)
CAR_ROWS = slice(66, 77)  # the car's bounding box (wheels included) in the state frame
CAR_COLS = slice(44, 52)
# robot action index -> CarRacing's discrete code. Measured in the view: CarRacing's code 1
# moves the road to the left of the frame, as the robot's "steer right" does, so they coincide.
TO_CARRACING_ACTION = np.array([0, 1, 2, 3, 4])


def carracing_mask(frame: np.ndarray) -> np.ndarray:
    """Road mask (64, 64) bool of a CarRacing state frame (96, 96, 3) uint8: low-saturation,
    not-dark pixels (asphalt 100-110 gray, white kerbs) of the car's crop, 2x upsampled.
    Under the car's box the mask repeats what is just ahead of it."""
    crop = np.asarray(frame)[CROP_ROWS, CROP_COLS].astype(np.int16)
    hi, lo = crop.max(axis=-1), crop.min(axis=-1)
    road = (hi - lo <= 25) & (hi >= 70)
    # the car (red body, black wheels) hides what is under it: take the row just ahead of it
    ahead = road[
        CAR_ROWS.start - CROP_ROWS.start - 2, CAR_COLS.start - CROP_COLS.start : CAR_COLS.stop - CROP_COLS.start
    ]
    road[
        CAR_ROWS.start - CROP_ROWS.start : CAR_ROWS.stop - CROP_ROWS.start,
        CAR_COLS.start - CROP_COLS.start : CAR_COLS.stop - CROP_COLS.start,
    ] = ahead.mean() >= 0.5
    return np.repeat(np.repeat(road, 2, axis=0), 2, axis=1)


def carracing_transform(frame: np.ndarray) -> np.ndarray:
    """CarRacing state frame (96, 96, 3) uint8 -> the CarRacing-style observation (64, 64, 3)
    uint8 that T_theta gives for the robot's camera."""
    return render_mask(carracing_mask(frame), car=True)


@dataclass(frozen=True)
class CarRacingConfig:
    action_repeat: int = 2  # CarRacing runs at 50 Hz; 2 frames = 40 ms per step
    max_steps: int = 1500  # steps (after the repeat)
    off_road_steps: int = 15  # terminate after this many steps with < 5 % road in view
    skip_zoom_steps: int = 25  # CarRacing zooms in during its first second: coast through it


class CarRacingDomain:
    """The CarRacing pretraining environment, observation and actions as the robot's.
    ``reset(seed) -> (obs, info)``, ``step(a) -> (obs, reward, terminated, truncated, info)``;
    ``info`` carries ``lap_completion`` (tiles visited / tiles), ``speed`` and ``mask``.
    Rewards are CarRacing's (+1000/N per new tile, -0.1 per frame)."""

    action_mode = "discrete"

    def __init__(self, cfg: CarRacingConfig = CarRacingConfig()):
        import gymnasium as gym

        self.cfg = cfg
        # CarRacing's own time limit is disabled; ours counts repeated steps
        self.env = gym.make("CarRacing-v3", continuous=False, domain_randomize=False, max_episode_steps=None).unwrapped
        self.max_steps = cfg.max_steps
        self._steps = 0
        self._off_road = 0

    def _info(self, frame: np.ndarray) -> tuple[np.ndarray, dict]:
        mask = carracing_mask(frame)
        car = self.env.car
        speed = float(np.linalg.norm(car.hull.linearVelocity)) if car is not None else 0.0
        lap = self.env.tile_visited_count / max(len(self.env.track), 1)
        return render_mask(mask, car=True), {"mask": mask, "speed": speed, "lap_completion": float(min(lap, 1.0))}

    def reset(self, seed: int | None = None):
        frame, _ = self.env.reset(seed=seed)
        for _ in range(self.cfg.skip_zoom_steps):
            frame, *_ = self.env.step(0)
        self.env.reward = 0.0
        self.env.prev_reward = 0.0
        self._steps, self._off_road = 0, 0
        return self._info(frame)

    def step(self, action: int):
        a = int(np.asarray(action).item())
        if not 0 <= a < 5:
            raise ValueError(f"action must be in 0..4, got {action!r}")
        total, terminated, reason = 0.0, False, None
        for _ in range(self.cfg.action_repeat):
            frame, r, term, _trunc, _ = self.env.step(int(TO_CARRACING_ACTION[a]))
            total += float(r)
            if term:
                terminated = True
                reason = "lap" if self.env.tile_visited_count >= len(self.env.track) * 0.95 else "out_of_playfield"
                break
        self._steps += 1
        obs, info = self._info(frame)
        self._off_road = self._off_road + 1 if info["mask"].mean() < 0.05 else 0
        if not terminated and self._off_road >= self.cfg.off_road_steps:
            terminated, reason = True, "off_road"
        truncated = not terminated and self._steps >= self.max_steps
        if terminated or truncated:
            info["termination"] = reason or "max_steps"
        return obs, total, terminated, truncated, info

    def close(self) -> None:
        self.env.close()


@dataclass(frozen=True)
class CarRacingTeacher:
    """Lane following on the observation's road mask: steer when the weighted road-centre
    offset leaves the dead band, otherwise accelerate below ``v_target`` and coast above."""

    far_weight: float = 0.6
    deadband: float = 0.12
    v_target: float = 28.0

    def act(self, mask: np.ndarray, speed: float) -> int:
        near, far, _ = road_offsets(mask)
        if np.isnan(near) and np.isnan(far):
            return 4 if speed > 10 else 3
        near = far if np.isnan(near) else near
        far = near if np.isnan(far) else far
        error = (1 - self.far_weight) * near + self.far_weight * far
        if error > self.deadband:
            return 1  # road centre to the right: steer right
        if error < -self.deadband:
            return 2
        return 3 if speed < self.v_target else 0


def run_carracing_episode(
    env: CarRacingDomain,
    policy,
    seed: int,
    max_steps: int | None = None,
    teacher: CarRacingTeacher = CarRacingTeacher(),
) -> dict[str, np.ndarray]:
    """One CarRacing episode with ``policy`` (``reset()``, ``act(obs, info)``), recorded in the
    format of :func:`rfwm.sim_bridge.robot.rollout.run_episode` that C-JEPA's replay reads: ``obs``
    (T+1, 64, 64, 3), ``action`` (T,), ``reward``, ``terminated``, ``truncated``,
    ``expert_action`` (the teacher's action in each state) and the scalars."""
    obs, info = env.reset(seed=seed)
    policy.reset()
    frames, actions, rewards, terms, truncs, experts = [obs], [], [], [], [], []
    reason = "max_steps"
    limit = max_steps or env.max_steps
    for t in range(limit):
        experts.append(teacher.act(info["mask"], info["speed"]))
        a = int(policy.act(obs, info))
        obs, r, terminated, truncated, info = env.step(a)
        truncated = truncated or (t + 1 == limit and not terminated)
        frames.append(obs)
        actions.append(a)
        rewards.append(r)
        terms.append(terminated)
        truncs.append(truncated)
        if terminated or truncated:
            reason = info.get("termination", "max_steps")
            break
    return {
        "obs": np.stack(frames),
        "action": np.asarray(actions, np.int64),
        "reward": np.asarray(rewards, np.float32),
        "terminated": np.asarray(terms, bool),
        "truncated": np.asarray(truncs, bool),
        "expert_action": np.asarray(experts, np.int64),
        "total_reward": np.asarray(float(np.sum(rewards))),
        "lap_completion": np.asarray(info["lap_completion"]),
        "steps": np.asarray(len(actions)),
        "termination": np.asarray(reason),
    }


class TeacherPolicy:
    """The teacher as a policy, with epsilon-random actions (exploration data)."""

    def __init__(self, rng: np.random.Generator, epsilon: float = 0.0, teacher: CarRacingTeacher = CarRacingTeacher()):
        self.rng, self.epsilon, self.teacher = rng, float(epsilon), teacher

    def reset(self) -> None:
        pass

    def act(self, obs, info) -> int:
        if self.epsilon and self.rng.random() < self.epsilon:
            return int(self.rng.integers(5))
        return self.teacher.act(info["mask"], info["speed"])
