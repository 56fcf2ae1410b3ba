"""``rfwm sweep-wjepa`` and ``rfwm sweep-resilience``: study grids run by ``rfwm sweep``'s engine."""

from __future__ import annotations

from pathlib import Path

import click

from rfwm.cli.common import option_group, spec_from_options, spec_option, user_errors
from rfwm.cli.sweep import engine_options, run_study
from rfwm.experiments.sweep.aliases import ResilienceStudySpec, WJEPAStudySpec
from rfwm.experiments.sweep.run import SweepSpec

ENGINE_KEYS = ("engine", "address", "workers", "retries", "seed")


def _split(kwargs: dict) -> tuple[dict, dict]:
    """A command's keyword arguments -> (study options, engine options)."""
    return (
        {k: v for k, v in kwargs.items() if k not in ENGINE_KEYS},
        {k: kwargs[k] for k in ENGINE_KEYS if k in kwargs},
    )


_wjepa_options = option_group(
    spec_option(WJEPAStudySpec, "repr", required=True),
    spec_option(WJEPAStudySpec, "parameter", required=True),
    spec_option(WJEPAStudySpec, "values", required=True, show_default=False),
    spec_option(WJEPAStudySpec, "data", required=True),
    spec_option(WJEPAStudySpec, "latents", required=True),
    *(
        spec_option(WJEPAStudySpec, n)
        for n in (
            "window_length",
            "segment_length",
            "hop",
            "dim",
            "delay",
            "pixels",
            "epochs",
            "heldout_seed",
            "episodes",
            "seed",
        )
    ),
)


@click.command("sweep-wjepa")
@_wjepa_options
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=Path("runs/sweep-wjepa"),
    show_default=True,
    help="Output directory (a rerun skips finished values).",
)
@engine_options
@user_errors
def sweep_wjepa_cmd(output, **kwargs):
    """L_P and generation time T_G vs one representation parameter (the paper's table).

    Writes the study grid OUTPUT/grid.toml (``kind = "train-wjepa"``, ``study = "wjepa"``,
    one axis: the parameter's field) and runs it like ``rfwm sweep``: one W-JEPA per value
    (same data, seed and epochs; other parameters as given) in OUTPUT/<field>=<value>/,
    finished values skipped on a re-run. Then every model is evaluated on the same fresh
    held-out laps (OUTPUT/heldout/): L_P at the horizon and T_G (median per-step cost of
    the online representation update). Writes OUTPUT/sweep_<repr>_<param>.json/.csv/.png.

    \b
    Examples:
      rfwm sweep-wjepa --repr spectrogram --param L --values 8,16,32 --data data/e1 --latents data/e1_latents -o sweep/
      rfwm sweep-wjepa --repr pi --param m --values 3,5,10 --data data/e1 --latents data/e1_latents -o sweep/
    """
    options, engine = _split(kwargs)
    spec = spec_from_options(WJEPAStudySpec, options | {"seed": kwargs["seed"]})
    summary = run_study("sweep-wjepa", spec, output, engine | {"seed": spec.seed})
    for kind, f in summary["files"].items():
        for r in f["rows"]:
            click.echo(
                f"{kind} {summary['param']} = {r['value']}: L_P at H {r['L_P_H']:.4f} +- {r['L_P_H_std']:.4f} W, "
                f"T_G {r['T_G_ms']:.3f} ms"
            )
        click.echo(f"wrote {f['json']}")


_resilience_options = option_group(
    *(
        spec_option(ResilienceStudySpec, n)
        for n in ("seeds", "ratios", "epochs", "controller", "onset", "max_steps", "scenarios", "spacing")
    )
)


@click.command("sweep-resilience")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=Path("runs/resilience"),
    show_default=True,
    help="Sweep directory (a rerun skips finished cells).",
)
@_resilience_options
@click.option("--force", is_flag=True, help="Rerun cells that already finished.")
@engine_options
@spec_option(SweepSpec, "seed")
@user_errors
def sweep_resilience_cmd(output, force, **kwargs):
    """E7 with and without adaptation (HSV re-alignment), and E8 over the r x E grid of the
    VAE repair (plus no adaptation).

    Writes the study grid OUTPUT/grid.toml (``kind = "closed-loop"``, ``study =
    "resilience"``) and runs it like ``rfwm sweep``: every cell is a closed-loop run in its
    own directory (OUTPUT/e7/..., OUTPUT/e8/...); finished cells (same values hash) are
    skipped on a rerun. Writes OUTPUT/sweep.json, OUTPUT/resilience.json and .csv (lap
    completion, reward, detections, adaptation time measured and modelled, interruption),
    OUTPUT/e7_reward.png (cumulative reward over time, with and without adaptation) and
    OUTPUT/e8_grid.png (recovery and sustainability over r x E).

    \b
    Example:
      rfwm sweep-resilience -o runs/resilience --seeds 0,1 --ratios 0.05,0.25,1 --epochs 1,3,10
    """
    options, engine = _split(kwargs)
    spec = spec_from_options(ResilienceStudySpec, options)
    summary = run_study("sweep-resilience", spec, output, engine, force=force)
    for row in summary["rows"]:
        tag = (
            f"{row['scenario']} {'adapt' if row['adapt'] else 'no adapt'}"
            + (f" r={row['ratio']:g} E={row['epochs']}" if row["ratio"] is not None else "")
            + f" seed {row['seed']}"
        )
        click.echo(
            f"{tag}: lap {100 * row['lap_completion']:.0f}% ({row['termination']}), reward "
            f"{row['total_reward']:.1f}, detections {row['detections']}, adaptation "
            f"{row['adaptation_wall_s'] or 0:.2f} s"
        )
    click.echo(f"wrote {summary['resilience']}")
