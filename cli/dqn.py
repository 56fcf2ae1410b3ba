"""``rfwm train-dqn`` and ``rfwm eval-dqn``: the model-free DQN baseline."""

from __future__ import annotations

import json
from pathlib import Path

import click

from rfwm.cli.common import LazyBar, atlas_bar, claim_output, spec_from_options, spec_option, user_errors
from rfwm.experiments.baselines import EvalDQNSpec, TrainDQNSpec


@click.command("train-dqn")
@spec_option(TrainDQNSpec, "scenario")
@spec_option(TrainDQNSpec, "data", multiple=True, required=True)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Trained Q-network .pt; none: dqn_<scenario>.pt.",
)
@click.option("--force", is_flag=True, help="Overwrite an existing model (not with --resume: it continues).")
@spec_option(TrainDQNSpec, "updates")
@spec_option(TrainDQNSpec, "collect_every")
@spec_option(TrainDQNSpec, "checkpoint_every")
@spec_option(TrainDQNSpec, "max_steps")
@spec_option(TrainDQNSpec, "threads")
@spec_option(TrainDQNSpec, "spacing")
@spec_option(TrainDQNSpec, "resume")
@spec_option(TrainDQNSpec, "seed")
@user_errors
def train_dqn_cmd(output, force, **options):
    """Train the DQN baseline (DQfD-style: double-DQN TD + margin loss on the PID teacher's labels).

    Same observations (CarRacing-style images, 4-frame stack), actions and episodes as
    C-JEPA. Writes OUTPUT, OUTPUT.ckpt.pt (resume), OUTPUT.json, OUTPUT_replay/.

    \b
    Example:
      rfwm train-dqn --scenario E1 --data data/e1_pid_eps -o models/dqn_e1.pt --updates 12000 --seed 0
    """
    from rfwm.experiments.baselines import train_dqn
    from rfwm.experiments.outputs import model_output

    spec = spec_from_options(TrainDQNSpec, options)
    output = model_output(output, f"dqn_{spec.scenario.lower()}.pt", force, spec.resume)
    claim_output(output)
    bar = LazyBar(auto_close=False, total=spec.updates, desc="train-dqn", unit="update")

    def show(m: dict) -> None:
        if bar.bar is not None:
            bar.bar.set_postfix(acc=f"{m['expert_accuracy']:.2f}", td=f"{m['td']:.3f}")

    with bar, atlas_bar() as atlas:
        result = train_dqn(spec, output, progress=bar.update, on_metrics=show, atlas_progress=atlas)
    if result["resumed_at"] is not None:
        click.echo(f"resumed at update {result['resumed_at']} from {result['checkpoint']}")
    click.echo(f"wrote {output}: {result['updates']} updates; final episode {json.dumps(result['final_episode'])}")


@click.command("eval-dqn")
@spec_option(EvalDQNSpec, "model", type=click.Path(path_type=Path))
@spec_option(EvalDQNSpec, "scenario")
@spec_option(EvalDQNSpec, "episodes")
@spec_option(EvalDQNSpec, "max_steps")
@spec_option(EvalDQNSpec, "spacing")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, help="Metrics .json.")
@spec_option(EvalDQNSpec, "seed")
@user_errors
def eval_dqn_cmd(output, **options):
    """Drive with the DQN baseline and report lap completion, time and reward.

    \b
    Example:
      rfwm eval-dqn --model models/dqn_e1.pt --episodes 3 --seed 7
    """
    from rfwm.experiments.baselines import evaluate_dqn

    spec = spec_from_options(EvalDQNSpec, options)
    with atlas_bar("ray tracing atlas") as atlas:
        evaluate_dqn(spec, output, on_episode=lambda row: click.echo(json.dumps(row)), atlas_progress=atlas)
