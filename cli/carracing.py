"""``rfwm collect-carracing``: teacher episodes in Gym CarRacing-v3 for pretraining C-JEPA."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import click
import numpy as np

from rfwm.infra.errors import InputError

from rfwm.cli.common import check_collect_config, collect_episodes, seed_option, user_errors, write_sidecar


def carracing_env(max_steps: int):
    """The CarRacing domain, or a one-line error when gymnasium's box2d extra is missing."""
    if max_steps < 1:
        raise InputError(f"--max-steps must be >= 1, got {max_steps}")
    try:
        import Box2D  # noqa: F401
    except ImportError:
        raise InputError("CarRacing needs gymnasium's box2d extra: pip install 'box2d==2.3.10' 'pygame-ce>=2.1.3' "
                         "(part of `make setup`)") from None
    from rfwm.sim_bridge.robot.carracing import CarRacingConfig, CarRacingDomain
    return CarRacingDomain(dataclasses.replace(CarRacingConfig(), max_steps=max_steps))


@click.command("collect-carracing")
@click.option("--episodes", type=int, default=8, show_default=True, help="Number of episodes.")
@click.option("--max-steps", type=int, default=1500, show_default=True, help="Step limit per episode (40 ms each).")
@click.option("--epsilon", type=float, default=0.2, show_default=True, help="Random-action rate of the teacher.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output directory.")
@seed_option
@user_errors
def collect_carracing_cmd(episodes, max_steps, epsilon, output, seed):
    """Collect lane-following teacher episodes in Gym CarRacing-v3 (the pretraining domain).

    Observations go through CarRacing's side of T_theta, so they are the same 64x64 images
    the robot's camera gives; actions are the robot's five. Writes OUTPUT/episode_NNNN.npz
    (obs, action, reward, terminated, truncated, expert_action: what `rfwm train-cjepa`
    replays), OUTPUT/index.json and OUTPUT/collect.json. Episode i uses track seed SEED+i;
    re-running resumes.

    \b
    Example:
      rfwm collect-carracing --episodes 8 -o data/carracing --seed 500
      rfwm train-cjepa --env carracing --data data/carracing -o models/cjepa_carracing.pt --updates 1500
    """
    from tqdm import tqdm

    from rfwm.sim_bridge.robot.carracing import CarRacingTeacher, TeacherPolicy, run_carracing_episode

    if episodes < 1:
        raise InputError(f"--episodes must be >= 1, got {episodes}")
    if not 0.0 <= epsilon <= 1.0:
        raise InputError(f"--epsilon must be in [0, 1], got {epsilon}")
    env = carracing_env(max_steps)
    output.mkdir(parents=True, exist_ok=True)
    config = {"env": "CarRacing-v3", "max_steps": max_steps, "epsilon": epsilon, "seed": seed,
              "domain": dataclasses.asdict(env.cfg), "teacher": dataclasses.asdict(CarRacingTeacher())}
    check_collect_config(output, config)
    write_sidecar(output / "collect", "collect-carracing", config, {"episodes": episodes})
    bar = tqdm(total=episodes, desc="collect-carracing", unit="episode")

    def run(i: int) -> dict:
        rec = run_carracing_episode(env, TeacherPolicy(np.random.default_rng([seed, i]), epsilon), seed=seed + i)
        bar.update(1)
        return rec

    def summarize(rec: dict) -> dict:
        return {"steps": int(rec["steps"]), "total_reward": float(rec["total_reward"]),
                "lap_completion": float(rec["lap_completion"]), "termination": str(rec["termination"])}
    collect_episodes(output, episodes, seed, run, summarize)
    bar.close()
    env.close()
