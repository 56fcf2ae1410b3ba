"""``rfwm train-vae`` and ``rfwm calibrate-detector`` (the E7/E8 study: ``rfwm sweep-resilience``, cli/studies.py)."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from rfwm.cli.common import (
    atlas_bar,
    claim_output,
    spec_from_options,
    spec_option,
    user_errors,
)
from rfwm.experiments.resilience import CalibrateDetectorSpec, TrainVAESpec


@click.command("train-vae")
@spec_option(TrainVAESpec, "data", multiple=True, required=True)
@click.option(
    "-o", "--output", type=click.Path(path_type=Path), default=None, help="VAE checkpoint .pt; none: vae_e1.pt."
)
@click.option("--force", is_flag=True, help="Overwrite an existing model.")
@spec_option(TrainVAESpec, "frames")
@spec_option(TrainVAESpec, "epochs")
@spec_option(TrainVAESpec, "threads")
@spec_option(TrainVAESpec, "seed")
@user_errors
def train_vae_cmd(output, force, **options):
    """Train the E8 repair VAE on nominal road masks; D_past is stored with it.

    Writes OUTPUT (loadable with weights_only=True), OUTPUT.json (config, data, loss,
    timing), OUTPUT_curves.png and OUTPUT_metrics.csv.

    \b
    Example:
      rfwm collect --scenario E1 --controller pid-eps --episodes 4 -o data/e1_vae_eps --seed 200
      rfwm train-vae --data data/e1_vae_eps -o models/vae_e1.pt --seed 0
    """
    from tqdm import tqdm

    from rfwm.experiments.outputs import model_output
    from rfwm.experiments.resilience import train_vae

    spec = spec_from_options(TrainVAESpec, options)
    output = model_output(output, "vae_e1.pt", force)
    claim_output(output)
    with tqdm(total=spec.epochs, desc="training VAE", unit="epoch") as bar:
        meta = train_vae(spec, output, progress=bar.update)
    click.echo(
        f"wrote {output}: {meta['frames']} masks, {spec.epochs} epochs in {meta['train_s']:.1f} s, "
        f"pixel error {100 * meta['pixel_error']:.2f}%"
    )


@click.command("calibrate-detector")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=Path("detector_e1.json"),
    show_default=True,
    help="Calibration JSON (the detector config and the nominal statistics).",
)
@spec_option(CalibrateDetectorSpec, "seeds")
@spec_option(CalibrateDetectorSpec, "controller")
@spec_option(CalibrateDetectorSpec, "window")
@spec_option(CalibrateDetectorSpec, "slack")
@spec_option(CalibrateDetectorSpec, "margin")
@spec_option(CalibrateDetectorSpec, "lens_margin")
@spec_option(CalibrateDetectorSpec, "runs_dir")
@spec_option(CalibrateDetectorSpec, "max_steps")
@spec_option(CalibrateDetectorSpec, "vae")
@spec_option(CalibrateDetectorSpec, "spacing")
@user_errors
def calibrate_detector_cmd(output, **options):
    """Calibrate the latent-inconsistency detector on nominal E1 laps.

    Runs the closed loop on E1 for each seed with the detector logging Delta_t (no
    adaptation). mu_0 is the nominal mean of Delta_t, kappa = SLACK x its standard
    deviation, and delta = MARGIN x the largest CUSUM statistic of the nominal runs, so
    the detector stays quiet on them; the percentiles are recorded beside it. The robot's
    lens check (the share of nominally-always-road pixels, from the VAE's D_past, hidden
    for K frames in a row) gets LENS_MARGIN x its nominal maximum (within 0.05..0.9).

    \b
    Examples:
      rfwm calibrate-detector --seeds 10,11,12,13 -o models/detector_e1.json
      rfwm calibrate-detector --vae models/vae_e1.pt --seeds 10,11 -o detector.json
    """
    from tqdm import tqdm

    from rfwm.experiments.resilience import calibrate_detector

    spec = spec_from_options(CalibrateDetectorSpec, options)
    with (
        atlas_bar("ray tracing atlas") as atlas,
        tqdm(total=len(spec.seeds) * spec.max_steps, desc="nominal closed loops", unit="step", file=sys.stderr) as bar,
    ):
        r = calibrate_detector(spec, output, progress=bar.update, atlas_progress=atlas)
    d = r["detector"]
    click.echo(
        f"mu0 = {d['mu0']:.4f}, kappa = {d['kappa']:.4f}, delta = {d['threshold']:.3f} ({spec.margin} x max "
        f"nominal CUSUM {r['max_cusum']:.3f}); Delta_t median {r['median_delta']:.3f}, 99th pct "
        f"{r['nominal_delta']['p99']:.3f}"
    )
    click.echo(
        f"lens check: nominal max {r['lens_check']['nominal_max']:.3f} -> threshold {d['lens_threshold']:.3f} "
        f"({spec.lens_margin} x max)"
    )
    click.echo(f"wrote {output}")
