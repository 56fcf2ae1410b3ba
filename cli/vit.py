"""``rfwm train-vit``: the ViT-token predictive baseline of E6."""

from __future__ import annotations

from pathlib import Path

import click

from rfwm.cli.common import claim_output, spec_from_options, spec_option, user_errors
from rfwm.experiments.baselines import TrainViTSpec


@click.command("train-vit")
@spec_option(TrainViTSpec, "data", multiple=True, required=True)
@click.option(
    "-o", "--output", type=click.Path(path_type=Path), default=None, help="Trained model .pt; none: vit_e1.pt."
)
@click.option("--force", is_flag=True, help="Overwrite an existing model (not with --resume: it continues).")
@spec_option(TrainViTSpec, "updates")
@spec_option(TrainViTSpec, "batch")
@spec_option(TrainViTSpec, "lr")
@spec_option(TrainViTSpec, "checkpoint_every")
@spec_option(TrainViTSpec, "threads")
@spec_option(TrainViTSpec, "resume")
@spec_option(TrainViTSpec, "seed")
@user_errors
def train_vit_cmd(output, force, **options):
    """Train the ViT-token baseline: BC of the PID teacher on tokens and predicted tokens,
    plus next-token prediction.

    Writes OUTPUT, OUTPUT.ckpt.pt (every --checkpoint-every updates; --resume), OUTPUT.json,
    OUTPUT_metrics.csv and OUTPUT_curves.png.

    \b
    Example:
      rfwm collect --scenario E1 --controller pid-eps --episodes 8 -o data/e1_vit_eps --seed 300
      rfwm train-vit --data data/e1_vit_eps -o models/vit_e1.pt --updates 1500 --seed 0
    """
    from tqdm import tqdm

    from rfwm.experiments.baselines import train_vit
    from rfwm.experiments.outputs import model_output

    spec = spec_from_options(TrainViTSpec, options)
    output = model_output(output, "vit_e1.pt", force, spec.resume)
    claim_output(output)
    with tqdm(total=spec.updates, desc="train-vit", unit="update") as bar:
        meta = train_vit(
            spec,
            output,
            progress=bar.update,
            on_metrics=lambda h: bar.set_postfix(loss=f"{h['loss']:.3f}", acc=f"{h['accuracy']:.2f}"),
        )
    final = meta["final"]
    click.echo(
        f"wrote {output}: {spec.updates} updates in {meta['train_s']:.0f} s, teacher accuracy {final['accuracy']:.2f}"
        if final
        else f"wrote {output}"
    )
