"""The camera PID lane follower (a baseline, and the teacher of the behaviour-cloned policies).

The PID reads the road mask of the camera image (image up = robot forward, image right =
robot right): the road centre's horizontal offset in a near band and a far band of rows
gives a lateral error and a heading error; the PID on their blend sets the yaw rate, and
the speed drops with the far error (curves).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.observation import TransformParams, road_mask


@dataclass(frozen=True)
class PIDGains:
    kp: float = 2.2
    ki: float = 0.05
    kd: float = 0.25
    far_weight: float = 0.6
    v_cruise: float = 0.33
    v_min: float = 0.15
    slow_down: float = 0.9
    dt: float = CONTROL_STEP_S


def road_offsets(mask: np.ndarray) -> tuple[float, float, float]:
    """(near, far, road fraction): the road centre offsets in [-1, 1] (+ = right of centre)
    in the bottom and top thirds of the image, and the fraction of road pixels."""
    h, w = mask.shape
    cols = (np.arange(w) + 0.5) / w * 2 - 1

    def band(rows):
        m = mask[rows]
        n = m.sum()
        return float((m * cols).sum() / n) if n > 0 else np.nan

    near = band(slice(2 * h // 3, h))
    far = band(slice(0, h // 3))
    return near, far, float(mask.mean())


# The discrete teacher drives at full speed (accelerate unless steering): its labels then
# depend on what the camera shows and the recent actions, not on a hidden speed set-point.
TEACHER_GAINS = PIDGains(kp=3.0, v_cruise=0.5, slow_down=0.0)


class PIDLaneFollower:
    """Continuous (v, omega) from the camera; ``act(rgb)`` -> np.array([v, omega])."""

    def __init__(self, gains: PIDGains = PIDGains(), theta: TransformParams = TransformParams()):
        self.g, self.theta = gains, theta
        self.reset()

    def reset(self) -> None:
        self.integral = 0.0
        self.prev_error = None
        self.last = np.array([0.0, 0.0])

    def act(self, rgb: np.ndarray) -> np.ndarray:
        g = self.g
        near, far, frac = road_offsets(road_mask(rgb, self.theta))
        if np.isnan(near) and np.isnan(far):
            return np.array([g.v_min, self.last[1]])  # road lost: keep turning, slowly
        near = far if np.isnan(near) else near
        far = near if np.isnan(far) else far
        error = (1 - g.far_weight) * near + g.far_weight * far
        self.integral = float(np.clip(self.integral + error * g.dt, -1.0, 1.0))
        deriv = 0.0 if self.prev_error is None else (error - self.prev_error) / g.dt
        self.prev_error = error
        omega = -(g.kp * error + g.ki * self.integral + g.kd * deriv)
        v = max(g.v_min, g.v_cruise * (1 - g.slow_down * min(abs(far), 1.0)))
        self.last = np.array([v, omega])
        return self.last.copy()


def discretize(
    command: np.ndarray,
    current: tuple[float, float],
    omega_deadband: float = 0.15,
    v_deadband: float = 0.03,
    v_full: float = np.inf,
) -> int:
    """Map a desired (v, omega) to the CarRacing action that moves the current command
    towards it: steering first (it matters more for staying on the road), then speed. A
    desired speed >= ``v_full`` (the robot's top speed) means: accelerate whenever not steering."""
    v_des, w_des = float(command[0]), float(command[1])
    v, w = current
    if w_des - w > omega_deadband:
        return 2  # steer left
    if w_des - w < -omega_deadband:
        return 1  # steer right
    if v_des - v > v_deadband or v_des >= v_full:
        return 3  # accelerate
    if v_des - v < -2 * v_deadband:
        return 4  # brake
    return 0  # coast
