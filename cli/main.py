"""The ``rfwm`` command-line entry point."""

from __future__ import annotations

import os

# Small per-window numeric work: keep BLAS/OpenMP pools from spinning on extra threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import click  # noqa: E402

from rfwm import __version__  # noqa: E402
from rfwm.cli.errors import RfwmGroup  # noqa: E402
from rfwm.cli.lazy import lazy_group  # noqa: E402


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


#: every command, by name: imported when it runs (rfwm.cli.lazy)
COMMANDS = {
    "example-csi": "rfwm.cli.representations:example_csi_cmd",
    "csi-info": "rfwm.cli.capture:csi_info_cmd",
    "spectrogram": "rfwm.cli.representations:spectrogram_cmd",
    "persistence-image": "rfwm.cli.representations:persistence_image_cmd",
    "scene": "rfwm.cli.radio:scene_cmd",
    "channel": "rfwm.cli.radio:channel_cmd",
    "atlas": "rfwm.cli.radio:atlas_group",
    "collect": "rfwm.cli.world:collect_cmd",
    "drive": "rfwm.cli.world:drive_cmd",
    "collect-carracing": "rfwm.cli.carracing:collect_carracing_cmd",
    "train-cjepa": "rfwm.cli.cjepa:train_cjepa_cmd",
    "eval-cjepa": "rfwm.cli.cjepa:eval_cjepa_cmd",
    "latents": "rfwm.cli.cjepa:latents_cmd",
    "train-dqn": "rfwm.cli.dqn:train_dqn_cmd",
    "eval-dqn": "rfwm.cli.dqn:eval_dqn_cmd",
    "train-wjepa": "rfwm.cli.wjepa:train_wjepa_cmd",
    "eval-wjepa": "rfwm.cli.wjepa:eval_wjepa_cmd",
    "sweep-wjepa": "rfwm.cli.studies:sweep_wjepa_cmd",
    "closed-loop": "rfwm.cli.closed_loop:closed_loop_cmd",
    "report": "rfwm.cli.closed_loop:report_cmd",
    "train-vae": "rfwm.cli.resilience:train_vae_cmd",
    "calibrate-detector": "rfwm.cli.resilience:calibrate_detector_cmd",
    "sweep-resilience": "rfwm.cli.studies:sweep_resilience_cmd",
    "sweep": "rfwm.cli.sweep:sweep_cmd",
    "warmup": "rfwm.cli.warmup:warmup_cmd",
    "train-vit": "rfwm.cli.vit:train_vit_cmd",
    "transfer-study": "rfwm.cli.transfer:transfer_study_cmd",
}
lazy_group(main, COMMANDS)

if __name__ == "__main__":
    main()
