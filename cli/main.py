"""The ``rfwm`` command-line entry point."""

from __future__ import annotations

import os

# Small per-window numeric work: keep BLAS/OpenMP pools from spinning on extra threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pathlib import Path  # noqa: E402

import click  # noqa: E402

from rfwm import __version__  # noqa: E402
from rfwm.cli.capture import csi_info_cmd  # noqa: E402
from rfwm.cli.carracing import collect_carracing_cmd  # noqa: E402
from rfwm.cli.cjepa import eval_cjepa_cmd, latents_cmd, train_cjepa_cmd  # noqa: E402
from rfwm.cli.closed_loop import closed_loop_cmd, report_cmd  # noqa: E402
from rfwm.cli.common import claim_output, spec_from_options, spec_option, user_errors  # noqa: E402
from rfwm.cli.dqn import eval_dqn_cmd, train_dqn_cmd  # noqa: E402
from rfwm.cli.errors import RfwmGroup  # noqa: E402
from rfwm.cli.radio import atlas_group, channel_cmd, scene_cmd  # noqa: E402
from rfwm.cli.representations import persistence_image_cmd, spectrogram_cmd  # noqa: E402
from rfwm.cli.resilience import calibrate_detector_cmd, train_vae_cmd  # noqa: E402
from rfwm.cli.studies import sweep_resilience_cmd, sweep_wjepa_cmd  # noqa: E402
from rfwm.cli.sweep import sweep_cmd  # noqa: E402
from rfwm.cli.transfer import transfer_study_cmd  # noqa: E402
from rfwm.cli.vit import train_vit_cmd  # noqa: E402
from rfwm.cli.warmup import warmup_cmd  # noqa: E402
from rfwm.cli.wjepa import eval_wjepa_cmd, train_wjepa_cmd  # noqa: E402
from rfwm.cli.world import collect_cmd, drive_cmd  # noqa: E402
from rfwm.experiments.representations import ExampleCSISpec  # noqa: E402


@click.group(cls=RfwmGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="rfwm")
@click.option("--debug", is_flag=True, help="Show the traceback of an unexpected error instead of one line.")
def main(debug):
    """rfwm: structured RF representations and wireless world models.

    \b
    Examples:
      rfwm example-csi -o csi.npz
      rfwm spectrogram csi.npz -o spec.npy --plot spec.png
      rfwm persistence-image csi.npz -o pi.npy --plot pi.png
      rfwm scene --plot scene.png
      rfwm channel --scenario E1 -o csi.npz --plot channel.png
      rfwm atlas info
      rfwm drive --scenario E1 --controller pid --video lap.gif --plot lap.png
      rfwm collect --scenario E1 --controller pid-eps --episodes 8 -o data/
      rfwm collect-carracing --episodes 8 -o data/carracing
      rfwm transfer-study --data data/e1_few -o runs/transfer --seeds 0,1,2
      rfwm train-wjepa --repr csi --data data/ --latents latents/ -o wjepa_csi.pt
      rfwm eval-wjepa --seed 7 -o eval/
      rfwm closed-loop --scenario E1 --controller proposed -o runs/e1/proposed_s0
      rfwm closed-loop --scenario E7 --adapt -o runs/e7/adapt_s0
      rfwm sweep-resilience -o runs/resilience --seeds 0,1,2
      rfwm sweep grid.toml -o runs/study --workers 2
      rfwm report runs/ -o report/
    """


@main.command("example-csi")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Output .npz (csi, positions, dt); none: csi.npz.",
)
@spec_option(ExampleCSISpec, "steps")
@spec_option(ExampleCSISpec, "speed")
@spec_option(ExampleCSISpec, "seed")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@user_errors
def example_csi_cmd(output, force, **options):
    """Write a synthetic multipath CSI series (T, 3, 8, 16) for trying the representations.

    A closed-form geometric model (line of sight plus point scatterers, 3 AP sites with 4x2
    arrays, 16 subcarriers over 20 MHz at 2.14 GHz) of a receiver driving a circle; the
    physics-based channel comes from Sionna RT instead.

    \b
    Example:
      rfwm example-csi -o csi.npz --steps 600 --seed 1
    """
    from rfwm.experiments.common import sidecar_path
    from rfwm.experiments.outputs import refuse_existing
    from rfwm.experiments.representations import example_csi_file

    output = Path("csi.npz") if output is None else output
    claim_output(output)
    refuse_existing(output, force, sidecar_path(output))
    r = example_csi_file(spec_from_options(ExampleCSISpec, options), output)
    click.echo(f"wrote {output} csi {tuple(r['shape'])}")


main.add_command(csi_info_cmd)
main.add_command(spectrogram_cmd)
main.add_command(persistence_image_cmd)
main.add_command(scene_cmd)
main.add_command(channel_cmd)
main.add_command(atlas_group)
main.add_command(collect_cmd)
main.add_command(drive_cmd)
main.add_command(collect_carracing_cmd)
main.add_command(train_cjepa_cmd)
main.add_command(eval_cjepa_cmd)
main.add_command(latents_cmd)
main.add_command(train_dqn_cmd)
main.add_command(eval_dqn_cmd)
main.add_command(train_wjepa_cmd)
main.add_command(eval_wjepa_cmd)
main.add_command(sweep_wjepa_cmd)
main.add_command(closed_loop_cmd)
main.add_command(report_cmd)
main.add_command(train_vae_cmd)
main.add_command(calibrate_detector_cmd)
main.add_command(sweep_resilience_cmd)
main.add_command(sweep_cmd)
main.add_command(warmup_cmd)
main.add_command(train_vit_cmd)
main.add_command(transfer_study_cmd)

if __name__ == "__main__":
    main()
