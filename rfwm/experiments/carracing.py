"""Teacher episodes in Gym CarRacing-v3, C-JEPA's pretraining domain (``rfwm collect-carracing``).

Observations go through CarRacing's side of T_theta, so they are the same 64x64 images the
robot's camera gives; actions are the robot's five. Episode i uses track seed SEED+i and
the teacher's exploration generator ``default_rng([SEED, i])``.

Example::

    collect_carracing(CollectCarRacingSpec(episodes=8, seed=500), Path("data/carracing"))
    # data/carracing/episode_0000.npz ... episode_0007.npz, index.json, collect.json
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.experiments.common import seed_param, write_sidecar
from rfwm.experiments.spec import Spec, param
from rfwm.sim_bridge.robot.carracing import CarRacingConfig

CARRACING_ENV = "CarRacing-v3"
_STEP_MS = f"{CarRacingConfig.action_repeat * 20} ms"  # CarRacing runs at 50 Hz


@dataclass(frozen=True)
class CollectCarRacingSpec(Spec):
    """``rfwm collect-carracing``: lane-following teacher episodes with epsilon-random actions."""

    episodes: int = param(8, "Number of episodes.", minimum=1)
    max_steps: int = param(CarRacingConfig.max_steps, f"Step limit per episode ({_STEP_MS} each).", minimum=1)
    epsilon: float = param(0.2, "Random-action rate of the teacher.", minimum=0.0, maximum=1.0)
    seed: int = seed_param()

    def config(self, env) -> dict:
        """What OUTPUT/collect.json records and a resumed collection must match (the episode
        count is not part of it: a re-run with more episodes extends the directory)."""
        from rfwm.sim_bridge.robot.carracing import CarRacingTeacher

        return {
            "env": CARRACING_ENV,
            "max_steps": self.max_steps,
            "epsilon": self.epsilon,
            "seed": self.seed,
            "domain": dataclasses.asdict(env.cfg),
            "teacher": dataclasses.asdict(CarRacingTeacher()),
        }


def collect_carracing(
    spec: CollectCarRacingSpec,
    output: Path,
    *,
    progress: Callable[[int], None] | None = None,
    on_episode: Callable[[int, dict], None] | None = None,
) -> dict:
    """Collect ``spec.episodes`` teacher episodes into ``output``: episode_NNNN.npz (obs,
    action, reward, terminated, truncated, expert_action: what ``rfwm train-cjepa`` replays),
    index.json (a summary row per episode) and collect.json (the config). Episodes already
    there are kept (a re-run resumes); a directory of another config is refused.
    ``progress(1)`` per episode run, ``on_episode(i, row)`` after episode i is written.
    Returns the counts of :func:`rfwm.experiments.data.collect_episodes`."""
    from rfwm.experiments.cjepa import carracing_env
    from rfwm.experiments.data import check_collect_config, collect_episodes
    from rfwm.sim_bridge.robot.carracing import TeacherPolicy, run_carracing_episode

    spec.validate()
    env = carracing_env(spec.max_steps)
    try:
        output.mkdir(parents=True, exist_ok=True)
        config = spec.config(env)
        check_collect_config(output, config)
        write_sidecar(output / "collect", "collect-carracing", config, {"episodes": spec.episodes})

        def run(i: int) -> dict:
            rec = run_carracing_episode(
                env, TeacherPolicy(np.random.default_rng([spec.seed, i]), spec.epsilon), seed=spec.seed + i
            )
            if progress is not None:
                progress(1)
            return rec

        return collect_episodes(output, spec.episodes, spec.seed, run, _summary, on_episode)
    finally:
        env.close()


def _summary(rec: dict) -> dict:
    return {
        "steps": int(rec["steps"]),
        "total_reward": float(rec["total_reward"]),
        "lap_completion": float(rec["lap_completion"]),
        "termination": str(rec["termination"]),
    }
