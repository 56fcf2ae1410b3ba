"""``rfwm collect-carracing``: teacher episodes in Gym CarRacing-v3 for pretraining C-JEPA."""

from __future__ import annotations

from pathlib import Path

import click

from rfwm.cli.common import echo_episode, spec_from_options, spec_option, user_errors
from rfwm.experiments.carracing import CollectCarRacingSpec


@click.command("collect-carracing")
@spec_option(CollectCarRacingSpec, "episodes")
@spec_option(CollectCarRacingSpec, "max_steps")
@spec_option(CollectCarRacingSpec, "epsilon")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=Path("data/carracing"),
    show_default=True,
    help="Output directory (a rerun resumes it).",
)
@spec_option(CollectCarRacingSpec, "seed")
@user_errors
def collect_carracing_cmd(output, **options):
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

    from rfwm.experiments.carracing import collect_carracing

    spec = spec_from_options(CollectCarRacingSpec, options)

    with tqdm(total=spec.episodes, desc="collect-carracing", unit="episode") as bar:
        counts = collect_carracing(spec, output, progress=bar.update, on_episode=echo_episode)
    rate = f", {counts['steps_per_s']:.0f} steps/s" if counts["steps_per_s"] else ""
    click.echo(f"wrote {counts['episodes']} episode(s) to {output}{rate}")
