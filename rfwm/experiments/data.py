"""Episodes in the PyBullet world with the Sionna channel: ``collect`` (a directory of
episodes for training) and ``drive`` (one episode, shown as a video and a trajectory plot).

Example::

    spec = CollectSpec(episodes=2, max_steps=500).validate()
    collect(spec, Path("data/"))          # data/episode_0000.npz, ..., index.json, collect.json
    drive(DriveSpec(controller="pid"), video=Path("lap.gif"), plot=Path("lap.png"))
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.experiments.common import argument_default, check_output_path, seed_param, write_sidecar
from rfwm.experiments.memory_floors import check_episode_memory
from rfwm.experiments.radio import carrier_param, scenario_param, scene_param, spacing_param
from rfwm.experiments.spec import Spec, param
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError
from rfwm.infra.io import load_json, save_json, save_npz
from rfwm.sim_bridge.radio.atlas import GridConfig
from rfwm.sim_bridge.robot.env import RoadLoopEnv
from rfwm.sim_bridge.robot.rollout import Policy, action_mode_for

CONTROLLER_HELP = (
    "pid: continuous PID lane following; pid-discrete: PID mapped to the 5 CarRacing actions; "
    "pid-eps: pid-discrete with epsilon-random actions; random: random held actions."
)
_STEP_MS = f"{CONTROL_STEP_S * 1e3:g} ms"

AtlasProgress = Callable[[int, int], None]  # (nodes ray-traced so far, nodes in the atlas)


def make_env(
    scenario: str,
    carrier: float | None,
    controller: str,
    max_steps: int,
    spacing: float | None,
    laps: int = 1,
    perturbation=None,
    atlas_progress: AtlasProgress | None = None,
    scene: Path | None = None,
) -> RoadLoopEnv:
    """The :class:`RoadLoopEnv` a ``controller`` drives (continuous actions for ``pid``, the
    discrete CarRacing actions otherwise), on the atlas grid of ``spacing`` m (``None``: the
    default grid). ``atlas_progress(done, total)`` is called while an atlas is ray-traced.
    ``scene``: a user scene file instead of the built-in yard."""
    mode = action_mode_for(controller)
    if max_steps < 1:
        raise InputError(f"--max-steps must be >= 1, got {max_steps}")
    grid = GridConfig() if spacing is None else GridConfig(spacing=spacing)
    kw = {} if perturbation is None else {"perturbation": perturbation}
    return RoadLoopEnv(
        scenario,
        carrier_hz=carrier,
        action_mode=mode,
        max_steps=max_steps,
        grid=grid,
        laps=laps,
        atlas_progress=atlas_progress,
        scene_file=scene,
        **kw,
    )


def _check_world(spec) -> None:
    action_mode_for(spec.controller)
    GridConfig(spacing=spec.spacing)


@dataclass(frozen=True)
class CollectSpec(Spec):
    """Episodes i = 0..episodes-1 of ``controller`` in ``scenario``, episode i reset with seed+i."""

    scenario: str = scenario_param()
    scene: Path | None = scene_param()
    carrier: float | None = carrier_param()
    controller: str = param("pid-eps", CONTROLLER_HELP)
    episodes: int = param(4, "Number of episodes.", minimum=1)
    max_steps: int = param(3000, f"Step limit per episode ({_STEP_MS} each).", minimum=1)
    epsilon: float = param(
        argument_default(Policy, "epsilon"), "Random-action rate of pid-eps.", minimum=0.0, maximum=1.0
    )
    spacing: float = spacing_param()
    seed: int = seed_param()

    def validate(self) -> "CollectSpec":
        super().validate()
        _check_world(self)
        check_episode_memory(self.max_steps)
        return self

    def config(self) -> dict:
        """What ``collect.json`` records and a resumed collection must match."""
        return {
            "scenario": self.scenario,
            "scene": None if self.scene is None else str(self.scene),
            "carrier": self.carrier,
            "controller": self.controller,
            "max_steps": self.max_steps,
            "epsilon": self.epsilon,
            "spacing": self.spacing,
            "seed": self.seed,
        }


@dataclass(frozen=True)
class DriveSpec(Spec):
    """One episode of ``controller`` in ``scenario`` from ``env.reset(seed=seed)``."""

    scenario: str = scenario_param()
    scene: Path | None = scene_param()
    carrier: float | None = carrier_param()
    controller: str = param("pid", CONTROLLER_HELP)
    laps: int = param(argument_default(RoadLoopEnv, "laps"), "Laps before the episode ends.", minimum=1)
    max_steps: int = param(argument_default(RoadLoopEnv, "max_steps"), f"Step limit ({_STEP_MS} each).", minimum=1)
    spacing: float = spacing_param()
    every: int = param(4, "Keep every N-th frame in the video.", minimum=1)
    seed: int = seed_param()

    def validate(self) -> "DriveSpec":
        super().validate()
        _check_world(self)
        check_episode_memory(self.max_steps)
        return self


# ------------------------------------------------------------------ collect


def check_collect_config(output: Path, config: dict, defaults: dict | None = None) -> None:
    """Refuse an episode directory whose ``collect.json`` records another config. A value
    recorded as null stands for ``defaults[key]`` (the default it resolved to)."""
    cfg_path = output / "collect.json"
    if cfg_path.exists():
        old = load_json(cfg_path, "collection config").get("params", {})
        defaults = defaults or {}
        recorded = {k: defaults.get(k) if old.get(k) is None else old.get(k) for k in config}
        if recorded != config:
            raise InputError(
                f"{output}: holds episodes collected with another config ({cfg_path}); use a new output directory"
            )


def collect_episodes(
    output: Path,
    episodes: int,
    seed: int,
    run: Callable[[int], dict],
    summarize: Callable[[dict], dict],
    on_episode: Callable[[int, dict], None] | None = None,
) -> dict:
    """Episodes i = 0..N-1 into OUTPUT/episode_NNNN.npz and OUTPUT/index.json (both written
    atomically), keeping those already there (a re-run resumes). ``run(i)`` returns the
    episode record, ``summarize(record)`` its index row; ``on_episode(i, row)`` is called
    after each episode written. Returns ``episodes`` (now on disk), ``written``, ``steps``
    (of the episodes written), ``seconds`` and ``steps_per_s`` (None when nothing was run)."""
    index_path = output / "index.json"
    index = load_json(index_path, "episode index") if index_path.exists() else {}
    t0 = time.perf_counter()
    total_steps = written = 0
    for i in range(episodes):
        path = output / f"episode_{i:04d}.npz"
        if path.exists() and str(i) in index:
            continue
        rec = run(i)
        save_npz(path, **rec)
        index[str(i)] = summarize(rec) | {"file": path.name, "seed": seed + i}
        save_json(index_path, index)
        total_steps += int(rec["steps"])
        written += 1
        if on_episode is not None:
            on_episode(i, index[str(i)])
    elapsed = time.perf_counter() - t0
    return {
        "episodes": len(index),
        "written": written,
        "steps": total_steps,
        "seconds": elapsed,
        "steps_per_s": total_steps / elapsed if total_steps else None,
    }


def collect(
    spec: CollectSpec,
    output: Path,
    *,
    progress: Callable[[int], None] | None = None,
    on_episode_start: Callable[[int], None] | None = None,
    on_episode: Callable[[int, dict], None] | None = None,
    atlas_progress: AtlasProgress | None = None,
) -> dict:
    """Collect synchronized episodes (image, action, reward, done, pose, CSI, target power)
    into ``output``: one compressed episode_NNNN.npz each, collect.json (the config) and
    index.json (one summary row per episode). ``progress(n)``: n env steps done;
    ``on_episode_start(i)`` before episode i runs, ``on_episode(i, row)`` after it is written.
    Returns :func:`collect_episodes`' counts."""
    from rfwm.sim_bridge.robot.rollout import episode_summary, run_episode

    spec.validate()
    output.mkdir(parents=True, exist_ok=True)
    check_collect_config(output, spec.config(), {"spacing": GridConfig.spacing})
    env = make_env(
        spec.scenario,
        spec.carrier,
        spec.controller,
        spec.max_steps,
        spec.spacing,
        atlas_progress=atlas_progress,
        scene=spec.scene,
    )
    try:
        write_sidecar(
            output / "collect",
            "collect",
            spec.config()
            | {
                "scenario_resolved": env.scenario.to_dict(),
                "reward": dataclasses.asdict(env.tracker.cfg),
                "theta": dataclasses.asdict(env.theta),
            },
            {"episodes": spec.episodes},
        )

        def run(i: int) -> dict:
            if on_episode_start is not None:
                on_episode_start(i)
            policy = Policy(spec.controller, env, np.random.default_rng([spec.seed, i]), spec.epsilon)
            on_step = None if progress is None else (lambda t: progress(1))
            return run_episode(env, policy, spec.seed + i, spec.max_steps, on_step=on_step)

        return collect_episodes(output, spec.episodes, spec.seed, run, episode_summary, on_episode)
    finally:
        env.close()


# ------------------------------------------------------------------ drive


def drive(
    spec: DriveSpec,
    output: Path | None = None,
    *,
    video: Path | None = None,
    plot: Path | None = None,
    atlas_progress: AtlasProgress | None = None,
) -> dict:
    """Drive one episode and show it: ``video`` (animated .gif, or a .png strip of 12 frames)
    of camera | observation, ``plot`` (.png trajectory on the scene map), ``output`` (the
    episode record as .npz); the summary goes to the JSON beside the first of output, video,
    plot. Returns the episode summary plus ``steps_per_s`` and ``mean_target_power_w``."""
    check_output_path(video, (".gif", ".png"))
    check_output_path(plot, (".png",))
    check_output_path(output, (".npz",))
    spec.validate()
    rec, summary, scene = _drive_episode(spec, atlas_progress)
    if video is not None:
        write_video(rec, video, spec.every)
    if plot is not None:
        from rfwm.sim_bridge.scene.plots import plot_trajectory

        plot_trajectory(
            scene,
            rec["pose"],
            plot,
            title=f"{spec.scenario} {spec.controller}: "
            f"{100 * summary['lap_completion']:.0f}% lap, reward {summary['total_reward']:.0f}",
            color_by=rec["velocity"][:, 0],
            color_label="speed [m/s]",
        )
    if output is not None:
        save_npz(output, **rec)
    sidecar = output or video or plot
    if sidecar is not None:
        write_sidecar(
            sidecar,
            "drive",
            {
                "scenario": spec.scenario,
                "carrier": spec.carrier,
                "controller": spec.controller,
                "laps": spec.laps,
                "max_steps": spec.max_steps,
                "seed": spec.seed,
            },
            summary,
        )
    return summary


def _drive_episode(spec: DriveSpec, atlas_progress: AtlasProgress | None) -> tuple[dict, dict, object]:
    """The episode record, its summary (with the step rate) and the scene it ran in."""
    from rfwm.sim_bridge.robot.rollout import episode_summary, run_episode

    env = make_env(
        spec.scenario,
        spec.carrier,
        spec.controller,
        spec.max_steps,
        spec.spacing,
        laps=spec.laps,
        atlas_progress=atlas_progress,
        scene=spec.scene,
    )
    try:
        policy = Policy(spec.controller, env, np.random.default_rng(spec.seed))
        t0 = time.perf_counter()
        rec = run_episode(env, policy, spec.seed, spec.max_steps)
        elapsed = time.perf_counter() - t0
    finally:
        env.close()
    summary = episode_summary(rec) | {
        "steps_per_s": float(rec["steps"]) / elapsed,
        "mean_target_power_w": float(np.mean(rec["target_power"])),
    }
    return rec, summary, env.scene


def video_frame(camera: np.ndarray, obs: np.ndarray, scale: int = 3) -> np.ndarray:
    """Camera (H, W, 3) | 2-pixel white gap | observation (H, W', 3), each pixel repeated
    ``scale`` x ``scale``: (scale*H, scale*(W+2+W'), 3) uint8."""
    gap = np.full((camera.shape[0], 2, 3), 255, np.uint8)
    row = np.concatenate([camera, gap, obs], axis=1)
    return np.repeat(np.repeat(row, scale, axis=0), scale, axis=1)


def write_video(rec: dict, path: Path, every: int) -> None:
    """Every ``every``-th step of the episode record as an animated GIF (real-time frame
    durations) or, for a .png path, a strip of 12 frames evenly spread over the episode."""
    frames = [video_frame(rec["camera"][t], rec["obs"][t]) for t in range(0, len(rec["obs"]), every)]
    if path.suffix == ".gif":
        _write_gif(frames, path, frame_ms=round(CONTROL_STEP_S * 1e3 * every))
    else:
        _write_strip(frames, path, every)


def _write_gif(frames: list[np.ndarray], path: Path, frame_ms: int) -> None:
    from PIL import Image

    from rfwm.infra.io import atomic_path

    imgs = [Image.fromarray(f) for f in frames]
    with atomic_path(path) as tmp:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=frame_ms, loop=0)


def _write_strip(frames: list[np.ndarray], path: Path, every: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure

    n = min(len(frames), 12)
    pick = np.linspace(0, len(frames) - 1, n).astype(int)
    fig, axes = plt.subplots(1, n, figsize=(2.2 * n, 1.4))
    for ax, k in zip(np.atleast_1d(axes), pick):
        ax.imshow(frames[k])
        ax.set_title(f"t={k * every * CONTROL_STEP_S:.1f} s", fontsize=7)
        ax.axis("off")
    save_figure(fig, path)
    plt.close(fig)
