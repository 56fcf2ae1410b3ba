"""``rfwm collect`` and ``rfwm drive``: episodes in the PyBullet world with the Sionna channel."""

from __future__ import annotations

import json
from pathlib import Path

import click

from rfwm.cli.common import atlas_bar, claim_output, spec_from_options, spec_option, user_errors
from rfwm.cli.radio import scenario_options
from rfwm.experiments.data import CONTROLLER_HELP, CollectSpec, DriveSpec

__all__ = ["CONTROLLER_HELP", "collect_cmd", "drive_cmd"]


@click.command("collect")
@scenario_options(CollectSpec)
@spec_option(CollectSpec, "controller")
@spec_option(CollectSpec, "episodes")
@spec_option(CollectSpec, "max_steps")
@spec_option(CollectSpec, "epsilon")
@spec_option(CollectSpec, "spacing")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Output directory (a rerun resumes it); none: data/<scenario>_<controller>.",
)
@spec_option(CollectSpec, "seed")
@user_errors
def collect_cmd(output, **options):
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

    from rfwm.cli.common import echo_episode
    from rfwm.experiments.data import collect
    from rfwm.experiments.outputs import collect_output

    spec = spec_from_options(CollectSpec, options)
    output = collect_output(spec.scenario, spec.controller, spec.scene) if output is None else output
    claim_output(output, directory=True)
    bar = None

    def start(i: int) -> None:
        nonlocal bar
        bar = tqdm(total=spec.max_steps, desc=f"episode {i}", unit="step", leave=False)

    def done(i: int, row: dict) -> None:
        bar.close()
        echo_episode(i, row)

    with atlas_bar("ray tracing atlas") as progress:
        r = collect(
            spec,
            output,
            progress=lambda n: bar.update(n),
            on_episode_start=start,
            on_episode=done,
            atlas_progress=progress,
        )
    rate = f", {r['steps_per_s']:.0f} steps/s" if r["steps"] else ""
    click.echo(f"wrote {r['episodes']} episode(s) to {output}{rate}")


@click.command("drive")
@scenario_options(DriveSpec)
@spec_option(DriveSpec, "controller")
@spec_option(DriveSpec, "laps")
@spec_option(DriveSpec, "max_steps")
@spec_option(DriveSpec, "spacing")
@click.option(
    "--video",
    type=click.Path(path_type=Path),
    default=None,
    help="Animated GIF (or a PNG strip) of camera | CarRacing-style observation.",
)
@spec_option(DriveSpec, "every")
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG of the trajectory on the scene map.")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, help="Save the episode as .npz.")
@spec_option(DriveSpec, "seed")
@user_errors
def drive_cmd(video, plot, output, **options):
    """Drive one episode with a controller and show it: video, trajectory plot, metrics.

    \b
    Examples:
      rfwm drive --scenario E1 --controller pid --video lap.gif --plot lap.png
      rfwm drive --scenario E2 --controller pid-discrete --video strip.png --every 40
    """
    from rfwm.experiments.data import drive

    spec = spec_from_options(DriveSpec, options)
    with atlas_bar("ray tracing atlas") as progress:
        summary = drive(spec, output, video=video, plot=plot, atlas_progress=progress)
    click.echo(json.dumps(summary, indent=2))
