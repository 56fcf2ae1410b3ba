"""Run controllers in the environment and record synchronized episodes.

An episode record holds, per step t = 0..T (observations) and t = 0..T-1 (transitions):
``obs`` (T+1, 64, 64, 3) uint8 CarRacing-style images, ``camera`` (T+1, 64, 64, 3) raw RGB,
``action`` (T,) int64 (discrete) or (T, 2) float32 (continuous v, omega request),
``command`` (T, 2) executed (v, omega), ``reward`` (T,), ``terminated`` / ``truncated`` (T,),
``pose`` (T+1, 3), ``velocity`` (T+1, 2), ``csi`` (T+1, 3, 8, 16) complex64,
``target_power`` (T+1,) [W], ``serving_ap`` (T+1,), ``time_s`` (T+1,), and for discrete actions ``expert_action`` (T,),
the PID teacher's action in each state.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from rfwm.baselines.exploration import RandomController
from rfwm.baselines.pid import TEACHER_GAINS, PIDLaneFollower, discretize
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError

CONTROLLERS = ("pid", "pid-discrete", "pid-eps", "random")
# pid: the continuous PID baseline (0.33 m/s). pid-discrete / pid-eps: the full-speed PID
# teacher (TEACHER_GAINS) through the CarRacing actions, pid-eps with epsilon-random actions.


def action_mode_for(controller: str) -> str:
    if controller not in CONTROLLERS:
        raise InputError(f"unknown controller {controller!r}; valid controllers: {', '.join(CONTROLLERS)}")
    return "continuous" if controller == "pid" else "discrete"


class Policy:
    """``act(obs, info) -> action`` for the env's action mode; ``reset()`` per episode."""

    def __init__(self, name: str, env, rng: np.random.Generator, epsilon: float = 0.2):
        action_mode_for(name)
        self.name, self.env, self.rng, self.epsilon = name, env, rng, float(epsilon)
        self.pid = PIDLaneFollower(theta=env.theta) if name == "pid" else PIDLaneFollower(TEACHER_GAINS, env.theta)
        self.random = RandomController(rng)

    def reset(self) -> None:
        self.pid.reset()
        self.random.reset()

    def act(self, obs: np.ndarray, info: dict):
        if self.name == "random":
            return self.random.act()
        cmd = self.pid.act(info["camera"])
        if self.name == "pid":
            return cmd.astype(np.float32)
        a = discretize(cmd, (self.env.filter.v, self.env.filter.omega), v_full=self.env.robot_cfg.v_max)
        if self.name == "pid-eps" and self.rng.random() < self.epsilon:
            a = int(self.rng.integers(5))
        return a


def run_episode(
    env,
    policy,
    seed: int,
    max_steps: int | None = None,
    on_step: Callable[[int], None] | None = None,
    teacher: bool = True,
) -> dict[str, np.ndarray]:
    """One episode from ``env.reset(seed=seed)`` with ``policy`` (``reset()``, ``act(obs, info)``);
    returns the record (see module docstring) plus scalars ``total_reward``,
    ``lap_completion``, ``steps`` and ``termination``. With ``teacher`` (discrete envs) each
    step also records ``expert_action``: what the PID teacher would have done in that state
    (labels on the policy's own states, DAgger-style, for bootstrapping C-JEPA's actor)."""
    obs, info = env.reset(seed=seed)
    policy.reset()
    teach = PIDLaneFollower(TEACHER_GAINS, env.theta) if (teacher and env.action_mode == "discrete") else None
    experts = []
    keys_obs = ("pose", "velocity", "csi", "target_power", "serving_ap", "time_s", "camera")
    rec = {k: [info[k]] for k in keys_obs}
    rec["obs"] = [obs]
    actions, commands, rewards, terms, truncs = [], [], [], [], []
    reason = "max_steps"
    limit = max_steps or env.max_steps
    for t in range(limit):
        if teach is not None:
            experts.append(
                discretize(teach.act(info["camera"]), (env.filter.v, env.filter.omega), v_full=env.robot_cfg.v_max)
            )
        a = policy.act(obs, info)
        obs, r, terminated, truncated, info = env.step(a)
        truncated = truncated or (t + 1 == limit and not terminated)
        actions.append(a)
        commands.append(info["command"])
        rewards.append(r)
        terms.append(terminated)
        truncs.append(truncated)
        rec["obs"].append(obs)
        for k in keys_obs:
            rec[k].append(info[k])
        if on_step is not None:
            on_step(t)
        if terminated or truncated:
            reason = info.get("termination", "max_steps")
            break
    out = {k: np.stack(v) for k, v in rec.items()}
    out["csi"] = out["csi"].astype(np.complex64)
    out["action"] = np.asarray(actions, dtype=np.float32 if env.action_mode == "continuous" else np.int64)
    out["command"] = np.asarray(commands, dtype=np.float32)
    out["reward"] = np.asarray(rewards, dtype=np.float32)
    out["terminated"] = np.asarray(terms, dtype=bool)
    out["truncated"] = np.asarray(truncs, dtype=bool)
    out["total_reward"] = np.asarray(float(np.sum(out["reward"], dtype=np.float64)))
    out["lap_completion"] = np.asarray(float(info["lap_completion"]))
    out["steps"] = np.asarray(len(rewards))
    out["termination"] = np.asarray(reason)
    if teach is not None:
        out["expert_action"] = np.asarray(experts, dtype=np.int64)
    return out


def episode_summary(rec: dict) -> dict:
    return {
        "steps": int(rec["steps"]),
        "total_reward": float(rec["total_reward"]),
        "lap_completion": float(rec["lap_completion"]),
        "termination": str(rec["termination"]),
        "completion_time_s": float(rec["steps"]) * CONTROL_STEP_S if float(rec["lap_completion"]) >= 1.0 else None,
    }
