"""``rfwm train-cjepa``, ``rfwm eval-cjepa`` and ``rfwm latents``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from rfwm.cli.common import LazyBar, atlas_bar, claim_output, option_group, spec_from_options, spec_option, user_errors
from rfwm.experiments import cjepa as runs
from rfwm.experiments.cjepa import EvalPolicySpec, LatentsSpec, TrainCJEPASpec

# ---------------------------------------------------------------- commands


#: The policy-evaluation options: the fields of :class:`EvalPolicySpec` but ``model``,
#: ``-o/--output`` and one-line errors.
eval_options = option_group(
    spec_option(EvalPolicySpec, "scenario"),
    spec_option(EvalPolicySpec, "episodes"),
    spec_option(EvalPolicySpec, "max_steps"),
    spec_option(EvalPolicySpec, "spacing"),
    click.option("-o", "--output", type=click.Path(path_type=Path), default=None, help="Metrics .json."),
    spec_option(EvalPolicySpec, "seed"),
    user_errors,
)


def _echo_json(row: dict) -> None:
    click.echo(json.dumps(row))


def _train_options(fn):
    opts = [
        spec_option(TrainCJEPASpec, "env"),
        spec_option(TrainCJEPASpec, "scenario"),
        click.option(
            "-o",
            "--output",
            type=click.Path(path_type=Path),
            default=None,
            help="Trained model .pt (weights + config); none: cjepa_<scenario or carracing>.pt.",
        ),
        click.option("--force", is_flag=True, help="Overwrite an existing model (not with --resume: it continues)."),
        spec_option(TrainCJEPASpec, "data", multiple=True),
    ]
    opts += [
        spec_option(TrainCJEPASpec, name)
        for name in (
            "prefill",
            "updates",
            "collect_every",
            "checkpoint_every",
            "max_steps",
            "batch",
            "seq",
            "threads",
            "spacing",
        )
    ]
    opts += [
        spec_option(TrainCJEPASpec, "resume", show_default=False),
        spec_option(TrainCJEPASpec, "init"),
        spec_option(TrainCJEPASpec, "skip_bc"),
        spec_option(TrainCJEPASpec, "stop_at_lap", show_default=False),
        spec_option(TrainCJEPASpec, "seed"),
        user_errors,
    ]
    return option_group(*opts)(fn)


@click.command("train-cjepa")
@_train_options
def train_cjepa_cmd(output, force, **options):
    """Train C-JEPA (world model + actor-critic) on replayed episodes and its own driving.

    The world model learns eq. (cjepa_loss) (+ the latent-prediction guard); the actor and
    critic learn in imagination, bootstrapped by behaviour cloning of the PID teacher's
    labels (recorded on every replayed state, the policy's own episodes included). Writes
    OUTPUT (model), OUTPUT.ckpt.pt (resume state, every --checkpoint-every updates),
    OUTPUT.json (config and results), OUTPUT_curves.png, OUTPUT_metrics.csv and
    OUTPUT_replay/ (the policy's episodes).

    \b
    Examples:
      rfwm collect --scenario E1 --controller pid-eps --episodes 8 -o data/ --seed 100
      rfwm train-cjepa --scenario E1 --data data/ -o models/cjepa_e1.pt --updates 3000 --seed 0
      rfwm train-cjepa --scenario E1 --data data/ -o models/cjepa_e1.pt --updates 4000 --resume
      rfwm train-cjepa --scenario E1 --data data/ --init base.pt --skip-bc 4 -o tuned.pt --updates 800
      rfwm train-cjepa --env carracing --data data/carracing -o models/cjepa_carracing.pt --updates 1500
      rfwm train-cjepa --data data/e1_few --init models/cjepa_carracing.pt --stop-at-lap -o ft.pt

    OUTPUT.json records ``steps_to_lap``: the env steps (replayed data set + the policy's
    episodes) until the first policy episode that completed a lap.
    """
    spec = spec_from_options(TrainCJEPASpec, options)
    prefill = LazyBar(
        desc=f"prefill ({'teacher' if spec.env == 'carracing' else 'pid-eps'})", unit="episode", total=spec.prefill
    )
    from rfwm.experiments.outputs import model_output

    tag = "carracing" if spec.env == "carracing" else spec.scenario.lower()
    output = model_output(output, f"cjepa_{tag}.pt", force, spec.resume)
    claim_output(output)
    bar = LazyBar(auto_close=False, total=spec.updates, desc="train-cjepa", unit="update")

    def on_resume(updates: int, checkpoint: Path) -> None:
        click.echo(f"resumed at update {updates} from {checkpoint}")
        bar.kwargs["initial"] = updates

    def on_update(last: dict) -> None:
        if last and bar.bar is not None:
            bar.bar.set_postfix(kl=f"{last['kl']:.2f}", bc_acc=f"{last['bc_accuracy']:.2f}")

    try:
        result = runs.train_cjepa(
            spec,
            output,
            progress=bar.update,
            on_update=on_update,
            on_resume=on_resume,
            prefill_progress=prefill.update,
            atlas_progress=atlas_bar().to,
        )
    finally:
        bar.close()
    click.echo(f"wrote {output}: {result['updates']} updates; final episode {json.dumps(result['final_episode'])}")


@click.command("eval-cjepa")
@spec_option(EvalPolicySpec, "model", help="C-JEPA checkpoint; none: the shipped cjepa_e1.")
@eval_options
def eval_cjepa_cmd(output, **options):
    """Drive with a trained C-JEPA policy and report lap completion, time and reward.

    \b
    Example:
      rfwm eval-cjepa --model models/cjepa_e1.pt --episodes 3 --seed 7 -o eval.json
    """
    spec = spec_from_options(EvalPolicySpec, options)
    runs.evaluate_cjepa(spec, output, on_episode=_echo_json, atlas_progress=atlas_bar().to)


@click.command("latents")
@spec_option(LatentsSpec, "model")
@spec_option(LatentsSpec, "data", required=True)
@click.option(
    "-o", "--output", type=click.Path(path_type=Path), default=None, help="Output directory; none: DATA_latents."
)
@spec_option(LatentsSpec, "horizon")
@click.option("--force", is_flag=True, help="Overwrite existing latents.")
@user_errors
def latents_cmd(output, force, **options):
    """Per-step C-JEPA latents (h_t, z_t) for every episode of a collected directory.

    Writes OUTPUT/episode_NNNN.npz with h (T+1, 200) and z (T+1, 1024) float32 (deterministic
    posterior), and the open-loop imagination from every step with the actions taken:
    h_imag (T+1, H, 200) float16 and z_imag (T+1, H, 32) uint8 class indices of
    (h, z)_{t+k|t}, k = 1..H -- what W-JEPA is conditioned on. Also OUTPUT/latents.json.

    \b
    Example:
      rfwm latents --model models/cjepa_e1.pt --data data/ -o latents/
    """
    from rfwm.experiments.outputs import refuse_existing

    spec = spec_from_options(LatentsSpec, options)
    output = Path(spec.data).with_name(Path(spec.data).name + "_latents") if output is None else output
    claim_output(output, directory=True)
    refuse_existing(output, force)
    bar = LazyBar(auto_close=False, desc="latents", unit="episode")
    try:
        info = runs.export_latents(spec, output, progress=bar.update)
    finally:
        bar.close()
    click.echo(f"wrote latents of {info['episodes']} episode(s) to {output}")
