"""``rfwm collect`` and ``rfwm drive``: episodes in the PyBullet world with the Sionna channel."""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import click
import numpy as np

from rfwm.infra.errors import InputError

from rfwm.cli.common import check_collect_config, check_output_path, collect_episodes, seed_option, user_errors, write_sidecar
from rfwm.cli.radio import scenario_options
from rfwm.infra.constants import CONTROL_STEP_S

CONTROLLER_HELP = ("pid: continuous PID lane following; pid-discrete: PID mapped to the 5 CarRacing actions; "
                   "pid-eps: pid-discrete with epsilon-random actions; random: random held actions.")


def _make_env(scenario, carrier, controller, max_steps, spacing, laps=1, perturbation=None):
    from tqdm import tqdm

    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv
    from rfwm.sim_bridge.robot.rollout import action_mode_for

    mode = action_mode_for(controller)
    if max_steps < 1:
        raise InputError(f"--max-steps must be >= 1, got {max_steps}")
    grid = GridConfig() if spacing is None else GridConfig(spacing=spacing)
    bar = None

    def progress(done, total):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc="ray tracing atlas", unit="node")
        bar.update(done - bar.n)

    kw = {} if perturbation is None else {"perturbation": perturbation}
    env = RoadLoopEnv(scenario, carrier_hz=carrier, action_mode=mode, max_steps=max_steps, grid=grid,
                      laps=laps, atlas_progress=progress, **kw)
    if bar is not None:
        bar.close()
    return env


@click.command("collect")
@scenario_options
@click.option("--controller", default="pid-eps", show_default=True, help=CONTROLLER_HELP)
@click.option("--episodes", type=int, default=4, show_default=True, help="Number of episodes.")
@click.option("--max-steps", type=int, default=3000, show_default=True, help="Step limit per episode (35 ms each).")
@click.option("--epsilon", type=float, default=0.2, show_default=True, help="Random-action rate of pid-eps.")
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output directory.")
@seed_option
@user_errors
def collect_cmd(scenario, carrier, controller, episodes, max_steps, epsilon, spacing, output, seed):
    """Collect synchronized episodes: image, action, reward, done, pose, CSI, target power.

    One compressed OUTPUT/episode_NNNN.npz per episode (written atomically) plus
    OUTPUT/collect.json (resolved config) and OUTPUT/index.json (per-episode summary).
    Episode i resets with seed SEED+i. Re-running the same command resumes: episodes
    already on disk are kept.

    \b
    Examples:
      rfwm collect --scenario E1 --controller pid-eps --episodes 8 -o data/
      rfwm collect --scenario E2 --controller random --episodes 2 --max-steps 500 -o data_e2/
    """
    from tqdm import tqdm

    from rfwm.sim_bridge.robot.rollout import Policy, episode_summary, run_episode

    if episodes < 1:
        raise InputError(f"--episodes must be >= 1, got {episodes}")
    if not 0.0 <= epsilon <= 1.0:
        raise InputError(f"--epsilon must be in [0, 1], got {epsilon}")
    output.mkdir(parents=True, exist_ok=True)
    config = {"scenario": scenario, "carrier": carrier, "controller": controller, "max_steps": max_steps,
              "epsilon": epsilon, "spacing": spacing, "seed": seed}
    check_collect_config(output, config)
    env = _make_env(scenario, carrier, controller, max_steps, spacing)
    write_sidecar(output / "collect", "collect",
                  config | {"scenario_resolved": env.scenario.to_dict(),
                            "reward": dataclasses.asdict(env.tracker.cfg), "theta": dataclasses.asdict(env.theta)},
                  {"episodes": episodes})

    def run(i: int) -> dict:
        policy = Policy(controller, env, np.random.default_rng([seed, i]), epsilon)
        with tqdm(total=max_steps, desc=f"episode {i}", unit="step", leave=False) as bar:
            return run_episode(env, policy, seed + i, max_steps, on_step=lambda t: bar.update(1))
    collect_episodes(output, episodes, seed, run, episode_summary)
    env.close()


def _write_gif(frames: list[np.ndarray], path: Path, frame_ms: int) -> None:
    from PIL import Image

    from rfwm.infra.io import atomic_path
    imgs = [Image.fromarray(f) for f in frames]
    with atomic_path(path) as tmp:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=frame_ms, loop=0)


def _frame(camera: np.ndarray, obs: np.ndarray, scale: int = 3) -> np.ndarray:
    gap = np.full((camera.shape[0], 2, 3), 255, np.uint8)
    row = np.concatenate([camera, gap, obs], axis=1)
    return np.repeat(np.repeat(row, scale, axis=0), scale, axis=1)


@click.command("drive")
@scenario_options
@click.option("--controller", default="pid", show_default=True, help=CONTROLLER_HELP)
@click.option("--laps", type=int, default=1, show_default=True, help="Laps before the episode ends.")
@click.option("--max-steps", type=int, default=4000, show_default=True, help="Step limit (35 ms each).")
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@click.option("--video", type=click.Path(path_type=Path), default=None,
              help="Animated GIF (or a PNG strip) of camera | CarRacing-style observation.")
@click.option("--every", type=int, default=4, show_default=True, help="Keep every N-th frame in the video.")
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG of the trajectory on the scene map.")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, help="Save the episode as .npz.")
@seed_option
@user_errors
def drive_cmd(scenario, carrier, controller, laps, max_steps, spacing, video, every, plot, output, seed):
    """Drive one episode with a controller and show it: video, trajectory plot, metrics.

    \b
    Examples:
      rfwm drive --scenario E1 --controller pid --video lap.gif --plot lap.png
      rfwm drive --scenario E2 --controller pid-discrete --video strip.png --every 40
    """
    from rfwm.infra.io import save_figure, save_npz
    from rfwm.sim_bridge.scene.plots import plot_trajectory
    from rfwm.sim_bridge.robot.rollout import Policy, episode_summary, run_episode

    if video is not None:
        check_output_path(video, (".gif", ".png"))
    if plot is not None:
        check_output_path(plot, (".png",))
    if output is not None:
        check_output_path(output, (".npz",))
    if every < 1:
        raise InputError(f"--every must be >= 1, got {every}")
    if laps < 1:
        raise InputError(f"--laps must be >= 1, got {laps}")
    env = _make_env(scenario, carrier, controller, max_steps, spacing, laps=laps)
    policy = Policy(controller, env, np.random.default_rng(seed))
    t0 = time.perf_counter()
    rec = run_episode(env, policy, seed, max_steps)
    elapsed = time.perf_counter() - t0
    env.close()
    summary = episode_summary(rec) | {"steps_per_s": float(rec["steps"]) / elapsed,
                                      "mean_target_power_w": float(np.mean(rec["target_power"]))}
    if video is not None:
        frames = [_frame(rec["camera"][t], rec["obs"][t]) for t in range(0, len(rec["obs"]), every)]
        if video.suffix == ".gif":
            _write_gif(frames, video, frame_ms=int(35 * every))
        else:
            import matplotlib
            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
            n = min(len(frames), 12)
            pick = np.linspace(0, len(frames) - 1, n).astype(int)
            fig, axes = plt.subplots(1, n, figsize=(2.2 * n, 1.4))
            for ax, k in zip(np.atleast_1d(axes), pick):
                ax.imshow(frames[k])
                ax.set_title(f"t={k * every * CONTROL_STEP_S:.1f} s", fontsize=7)
                ax.axis("off")
            save_figure(fig, video)
            plt.close(fig)
    if plot is not None:
        plot_trajectory(env.scene, rec["pose"], plot, title=f"{scenario} {controller}: "
                        f"{100 * summary['lap_completion']:.0f}% lap, reward {summary['total_reward']:.0f}",
                        color_by=rec["velocity"][:, 0], color_label="speed [m/s]")
    if output is not None:
        save_npz(output, **rec)
    sidecar = output or video or plot
    if sidecar is not None:
        write_sidecar(sidecar, "drive", {"scenario": scenario, "carrier": carrier, "controller": controller,
                                         "laps": laps, "max_steps": max_steps, "seed": seed}, summary)
    click.echo(json.dumps(summary, indent=2))
