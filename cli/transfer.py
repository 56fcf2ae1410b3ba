"""``rfwm transfer-study``: environment steps to a first lap with and without CarRacing
pretraining, as a study grid run by ``rfwm sweep``'s engine."""

from __future__ import annotations

import json
from pathlib import Path

import click

from rfwm.cli.common import spec_from_options, spec_option, user_errors
from rfwm.cli.sweep import engine_options, run_study
from rfwm.experiments.sweep.aliases import TransferStudySpec
from rfwm.experiments.sweep.run import SweepSpec

ENGINE_KEYS = ("engine", "address", "workers", "retries", "seed")


@click.command("transfer-study")
@spec_option(TransferStudySpec, "data", required=True)
@spec_option(TransferStudySpec, "pretrained")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=Path("runs/transfer"),
    show_default=True,
    help="Output directory (a rerun skips finished runs).",
)
@spec_option(TransferStudySpec, "seeds")
@spec_option(TransferStudySpec, "updates")
@spec_option(TransferStudySpec, "collect_every")
@spec_option(TransferStudySpec, "max_steps")
@spec_option(TransferStudySpec, "threads")
@spec_option(TransferStudySpec, "spacing")
@engine_options
@spec_option(SweepSpec, "seed")
@user_errors
def transfer_study_cmd(output, **kwargs):
    """Steps to a completed lap with and without CarRacing pretraining (paper Sec. III-F).

    For every seed, fine-tunes C-JEPA in the PyBullet world (E1) from the same episodes
    twice: from a fresh network and from the CarRacing-pretrained one (same network, the
    observation transform T_theta makes the images alike). Each run is a ``train-cjepa``
    cell with ``stop_at_lap``: every --collect-every updates the current policy drives one
    episode, and the run stops at the first completed lap. The measure is the PyBullet env
    steps used until then (the given episodes + the policy's episodes).

    Writes the study grid OUTPUT/grid.toml (``kind = "train-cjepa"``, ``study =
    "transfer"``) and runs it like ``rfwm sweep``: one run directory per arm and seed
    (OUTPUT/scratch_sS/, OUTPUT/pretrained_sS/); finished runs are kept on a re-run
    and an interrupted one continues from its checkpoint. Writes OUTPUT/transfer.json (per-run
    rows and the summary), transfer.csv and transfer.png.

    \b
    Example:
      rfwm collect --scenario E1 --controller pid-eps --episodes 2 -o data/e1_few --seed 900
      rfwm transfer-study --data data/e1_few -o runs/transfer --seeds 0,1,2
    """
    spec = spec_from_options(TransferStudySpec, {k: v for k, v in kwargs.items() if k not in ENGINE_KEYS})
    summary = run_study("transfer-study", spec, output, {k: kwargs[k] for k in ENGINE_KEYS})
    for r in summary["rows"]:
        lapped = r["env_steps_to_lap"] is not None
        click.echo(
            f"{r['arm']:10s} seed {r['seed']}: "
            + (
                f"lap after {r['updates_to_lap']} updates, {r['env_steps_to_lap']} env steps"
                if lapped
                else f"no lap within {spec.updates} updates"
            )
        )
    click.echo(json.dumps(summary["summary"]))
