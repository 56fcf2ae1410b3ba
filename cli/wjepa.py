"""``rfwm train-wjepa`` and ``rfwm eval-wjepa`` (the parameter study: ``rfwm sweep-wjepa``, cli/studies.py)."""

from __future__ import annotations

from pathlib import Path

import click

from rfwm.cli.common import LazyBar, atlas_bar, claim_output, option_group, spec_from_options, spec_option, user_errors
from rfwm.experiments import wjepa as runs
from rfwm.experiments.wjepa import EvalWJEPASpec, TrainWJEPASpec

_REPR_FIELDS = ("window_length", "segment_length", "hop", "dim", "delay", "pixels")


def _train_options(fn):
    opts = [
        spec_option(TrainWJEPASpec, "repr"),
        spec_option(TrainWJEPASpec, "data"),
        spec_option(TrainWJEPASpec, "latents"),
        spec_option(TrainWJEPASpec, "episodes"),
        click.option(
            "-o",
            "--output",
            type=click.Path(path_type=Path),
            default=None,
            help="Output checkpoint (.pt); none: wjepa_<repr>.pt in the working directory.",
        ),
        click.option(
            "--force", is_flag=True, help="Overwrite an existing checkpoint (not with --resume: it continues)."
        ),
    ]
    opts += [
        spec_option(TrainWJEPASpec, name)
        for name in _REPR_FIELDS
        + (
            "epochs",
            "batch",
            "lr",
            "lr_decay",
            "weight_decay",
            "ema",
            "horizon",
            "condition",
            "val_episodes",
            "threads",
        )
    ]
    opts += [
        spec_option(TrainWJEPASpec, "resume", show_default=False),
        spec_option(TrainWJEPASpec, "no_cache", show_default=False),
        spec_option(TrainWJEPASpec, "seed"),
        user_errors,
    ]
    return option_group(*opts)(fn)


@click.command("train-wjepa")
@_train_options
def train_wjepa_cmd(output, force, **options):
    """Train W-JEPA on collected episodes and their C-JEPA latents.

    Representations are computed with the fast kernels and cached (keyed by the CSI and
    the parameters). Writes OUTPUT (best-validation weights, torch, weights_only),
    OUTPUT.ckpt.pt (every epoch; --resume continues from it), OUTPUT.json (config,
    validation L_P per horizon vs last-value and linear AR), OUTPUT_metrics.csv and
    OUTPUT_curves.png.

    \b
    Examples:
      rfwm train-wjepa                  # the default E1 data set (collected once, cached) -> wjepa_csi.pt
      rfwm collect --scenario E1 --controller pid-eps --episodes 16 --max-steps 3000 -o data/e1 --seed 100
      rfwm latents --data data/e1 -o data/e1_latents
      rfwm train-wjepa --repr csi --data data/e1 --latents data/e1_latents -o wjepa_csi.pt
      rfwm train-wjepa --repr pi --dim 5 --window-length 64 --data data/e1 --latents data/e1_latents -o wjepa_pi.pt
      rfwm train-wjepa --repr spectrogram --no-condition --data data/e1 --latents data/e1_latents -o spec_uncond.pt
    """
    from rfwm.experiments.common import sidecar_path
    from rfwm.experiments.outputs import refuse_existing

    spec = spec_from_options(TrainWJEPASpec, options)
    output = Path(f"wjepa_{spec.repr}.pt") if output is None else output
    claim_output(output)
    if not spec.resume:
        refuse_existing(output, force, sidecar_path(output))
    bar = LazyBar(desc="epoch", unit="batch", leave=False)
    laps = LazyBar(auto_close=False, desc="collecting the default data set", unit="step", leave=False)
    atlas = atlas_bar()

    def on_epoch(row: dict) -> None:
        bar.close()
        val = f", val L_P@H {row['val_L_P_H']:.4f} W" if "val_L_P_H" in row else ""
        click.echo(
            f"epoch {row['epoch']}: L_P {row['L_P']:.4f} W, L_W {row['L_W']:.4f}{val} ({row['seconds']:.1f} s)",
            err=True,
        )

    try:
        result = runs.train_wjepa(
            spec,
            output,
            on_batch=bar.to,
            on_epoch=on_epoch,
            on_status=lambda s: (laps.close(), click.echo(s, err=True)),
            data_progress=lambda n: (atlas.close(), laps.update(n)),
            atlas_progress=atlas.to,
        )
    finally:
        atlas.close()
        laps.close()
        bar.close()
    if "val_L_P" in result:
        v = result["val_L_P"]
        click.echo(
            f"validation L_P at H={spec.horizon}: W-JEPA {v['wjepa'][-1]:.4f} W, last value "
            f"{v['last_value'][-1]:.4f} W, linear AR {v['linear_ar'][-1]:.4f} W"
        )
    click.echo(f"wrote {output} ({result['train_seconds']:.0f} s, {result['seconds_per_epoch']:.1f} s/epoch)")


@click.command("eval-wjepa")
@spec_option(EvalWJEPASpec, "model", multiple=True)
@spec_option(EvalWJEPASpec, "data")
@spec_option(EvalWJEPASpec, "latents")
@spec_option(EvalWJEPASpec, "scenario")
@spec_option(EvalWJEPASpec, "controller")
@spec_option(EvalWJEPASpec, "episodes")
@spec_option(EvalWJEPASpec, "max_steps")
@spec_option(EvalWJEPASpec, "spacing")
@spec_option(EvalWJEPASpec, "cjepa")
@spec_option(EvalWJEPASpec, "sweeps")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=Path("eval_wjepa"),
    show_default=True,
    help="Output directory (held-out laps collected there are reused).",
)
@spec_option(EvalWJEPASpec, "seed")
@user_errors
def eval_wjepa_cmd(output, **options):
    """Power-prediction error L_P per horizon on held-out laps, against the baselines.

    Evaluates each model and, on the same steps, last value (p_hat_{t+k} = p_t), a linear
    AR predictor on the power history (fitted on the models' training laps), and the
    models trained without (h, z). With no --data, fresh laps are collected with reset
    seeds SEED.. (refused if they overlap the training seeds) and their latents computed.
    Writes OUTPUT/metrics.json (per name: L_P and L_P_std lists over k = 1..H in W;
    T_G_ms and step_ms per representation), OUTPUT/metrics.csv, prediction_error.png,
    error_boxes.png and power_trace.png.

    \b
    Examples:
      rfwm eval-wjepa --seed 7 -o eval/
      rfwm eval-wjepa --model wjepa_pi.pt --data data/test --latents data/test_latents -o eval_pi/
      rfwm eval-wjepa --seed 7 --sweeps sweep/ -o eval/     # + L_P and T_G vs L, m, tau
    """
    spec = spec_from_options(EvalWJEPASpec, options)
    laps = LazyBar(auto_close=False, desc="held-out laps", unit="step", leave=False)
    models = LazyBar(auto_close=False, desc="evaluating", unit="model")
    atlas = atlas_bar()

    def model_done(n: int) -> None:
        laps.close()
        models.update(n)

    try:
        metrics = runs.evaluate_wjepa(
            spec,
            output,
            progress=model_done,
            lap_progress=lambda n: (atlas.close(), laps.update(n)),
            atlas_progress=atlas.to,
        )
    finally:
        atlas.close()
        laps.close()
        models.close()
    H, summary = metrics["horizon"], metrics["summary"]
    for n in runs.predictor_names(metrics):
        click.echo(f"{n:28s} L_P(k=1..{H}) = " + " ".join(f"{v:.4f}" for v in metrics[n]["L_P"]) + " W")
    if summary:
        click.echo(
            f"best {summary['best']}: {100 * summary['reduction_vs_last_value_H']:.0f}% lower L_P than "
            f"last value at H={H}"
        )
    click.echo(f"wrote {output / 'metrics.json'}")
