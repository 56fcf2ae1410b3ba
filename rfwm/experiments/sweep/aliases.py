"""The study commands' options and the grids they stand for.

``rfwm sweep-wjepa``, ``rfwm sweep-resilience`` and ``rfwm transfer-study`` write one of
these grids into their output directory (``OUTPUT/grid.toml``, once it validated) and run it
with ``rfwm sweep``'s engine; ``rfwm sweep OUTPUT/grid.toml -o OUTPUT`` reruns the same study. Paths in
the grids are absolute, so a grid runs the same from any directory.

Example::

    spec = ResilienceStudySpec(seeds=(0, 1), ratios=(0.1,), epochs=(5,)).validate()
    Path("runs/r/grid.toml").write_text(study_grid_text(spec, Path("runs/r"), "sweep-resilience"))
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from rfwm.experiments.cjepa import TrainCJEPASpec
from rfwm.experiments.closed_loop import ClosedLoopSpec
from rfwm.experiments.spec import Spec, param
from rfwm.experiments.sweep.study_wjepa import WJEPAStudyOptions
from rfwm.experiments.wjepa import TrainWJEPASpec
from rfwm.infra.errors import InputError

#: sweep-wjepa's --param -> the train-wjepa field it sweeps
WJEPA_PARAMS = {"L": "segment_length", "m": "dim", "tau": "window_length"}
#: representation fields of train-wjepa that sweep-wjepa passes through
WJEPA_REPR_FIELDS = ("window_length", "segment_length", "hop", "dim", "delay", "pixels")


def _absolute(path: Path | None) -> str | None:
    return None if path is None else str(Path(path).expanduser().absolute())


@dataclass(frozen=True)
class WJEPAStudySpec(Spec):
    """``rfwm sweep-wjepa``: one W-JEPA per value of one representation parameter."""

    repr: str | None = param(None, "Representation of the trained models.", choices=("spectrogram", "pi"))
    parameter: str | None = param(
        None,
        "L: spectrogram segment length; m: PI embedding dimension; tau: window length.",
        choices=tuple(WJEPA_PARAMS),
        flag="--param",
    )
    values: tuple[int, ...] = param((), "Comma-separated values, e.g. 8,16,32.")
    data: Path | None = param(None, "Training episodes.")
    latents: Path | None = param(None, "Their C-JEPA latents.")
    window_length: int = param(
        TrainWJEPASpec.field_default("window_length"), TrainWJEPASpec.field_help("window_length"), minimum=1
    )
    segment_length: int = param(
        TrainWJEPASpec.field_default("segment_length"), TrainWJEPASpec.field_help("segment_length"), minimum=1
    )
    hop: int | None = param(None, TrainWJEPASpec.field_help("hop"), minimum=1)
    dim: int = param(TrainWJEPASpec.field_default("dim"), TrainWJEPASpec.field_help("dim"), minimum=1)
    delay: int = param(TrainWJEPASpec.field_default("delay"), TrainWJEPASpec.field_help("delay"), minimum=1)
    pixels: int = param(TrainWJEPASpec.field_default("pixels"), TrainWJEPASpec.field_help("pixels"), minimum=1)
    epochs: int = param(10, "Training epochs per value.", minimum=1)
    heldout_seed: int = param(
        WJEPAStudyOptions.field_default("heldout_seed"), "Reset seed of the held-out laps.", minimum=0
    )
    episodes: int = param(WJEPAStudyOptions.field_default("episodes"), "Held-out laps.", minimum=1)
    seed: int = param(TrainWJEPASpec.field_default("seed"), "Training seed of every model.")

    def validate(self) -> WJEPAStudySpec:
        super().validate()
        for name, flag in (("repr", "--repr"), ("parameter", "--param"), ("data", "--data"), ("latents", "--latents")):
            if getattr(self, name) is None:
                raise InputError(f"{flag} is required")
        if not self.values:
            raise InputError("--values is empty")
        if self.parameter == "L" and self.repr != "spectrogram" or self.parameter == "m" and self.repr != "pi":
            raise InputError(f"--param {self.parameter} does not apply to --repr {self.repr}")
        return self

    def grid(self) -> dict:
        swept = WJEPA_PARAMS[self.parameter]
        fixed = {"repr": self.repr, "data": _absolute(self.data), "latents": _absolute(self.latents)}
        for name in WJEPA_REPR_FIELDS:
            if name != swept and not (name == "hop" and swept == "segment_length"):  # hop None: L/2 of each L
                fixed[name] = getattr(self, name)
        fixed |= {"epochs": self.epochs, "seed": self.seed}
        return {
            "kind": "train-wjepa",
            "study": "wjepa",
            "study_options": {"parameter": swept, "heldout_seed": self.heldout_seed, "episodes": self.episodes},
            "fixed": fixed,
            "axes": {swept: list(self.values)},
        }


@dataclass(frozen=True)
class ResilienceStudySpec(Spec):
    """``rfwm sweep-resilience``: E7 with and without adaptation, E8 over r x E and without."""

    seeds: tuple[int, ...] = param((0,), "Closed-loop seeds, e.g. 0,1,2.")
    ratios: tuple[float, ...] = param((0.05, 0.25, 1.0), "E8: data ratios r.")
    epochs: tuple[int, ...] = param((1, 3, 10), "E8: adaptation epochs E.")
    controller: str = param(
        ClosedLoopSpec.field_default("controller"), "Latent controller of every run.", choices=("proposed", "always")
    )
    onset: int = param(ClosedLoopSpec.field_default("onset"), ClosedLoopSpec.field_help("onset"), minimum=0)
    max_steps: int = param(ClosedLoopSpec.field_default("max_steps"), ClosedLoopSpec.field_help("max_steps"), minimum=1)
    scenarios: tuple[str, ...] = param(("E7", "E8"), "Which of E7, E8 to run.")
    spacing: float | None = param(None, ClosedLoopSpec.field_help("spacing"))

    def validate(self) -> ResilienceStudySpec:
        super().validate()
        if not self.seeds:
            raise InputError("--seeds is empty")
        which = {s.strip().upper() for s in self.scenarios}
        if not which or not which <= {"E7", "E8"}:
            raise InputError(f"--scenarios must list E7 and/or E8, got {','.join(self.scenarios)!r}")
        if "E8" in which and (
            not self.ratios
            or not self.epochs
            or any(not 0 < r <= 1 for r in self.ratios)
            or any(e < 1 for e in self.epochs)
        ):
            raise InputError(
                f"--ratios must be in (0, 1] and --epochs >= 1, got {list(self.ratios)}, {list(self.epochs)}"
            )
        return self

    def grid(self) -> dict:
        which = {s.strip().upper() for s in self.scenarios}
        blocks = []
        if "E7" in which:
            blocks += [
                {"name": "e7/noadapt_s{seed}", "fixed": {"scenario": "E7", "mode": "hsv", "adapt": False}},
                {"name": "e7/adapt_s{seed}", "fixed": {"scenario": "E7", "mode": "hsv", "adapt": True}},
            ]
        if "E8" in which:
            blocks += [
                {"name": "e8/noadapt_s{seed}", "fixed": {"scenario": "E8", "mode": "vae", "adapt": False}},
                {
                    "name": "e8/r{ratio:g}_E{epochs}_s{seed}",
                    "fixed": {"scenario": "E8", "mode": "vae", "adapt": True},
                    "axes": {"ratio": list(self.ratios), "epochs": list(self.epochs)},
                },
            ]
        return {
            "kind": "closed-loop",
            "study": "resilience",
            "fixed": {
                "controller": self.controller,
                "max_steps": self.max_steps,
                "onset": self.onset,
                "spacing": self.spacing,
            },
            "axes": {"seed": list(self.seeds)},
            "blocks": blocks,
        }


@dataclass(frozen=True)
class TransferStudySpec(Spec):
    """``rfwm transfer-study``: C-JEPA fine-tuned in PyBullet from scratch and from the
    CarRacing-pretrained network, per seed, each stopping at its first lap."""

    data: Path | None = param(None, "PyBullet episodes from `rfwm collect` that both arms start from.")
    pretrained: Path | None = param(
        None, "C-JEPA pretrained in CarRacing (`rfwm train-cjepa --env carracing`); none: the shipped cjepa_carracing."
    )
    seeds: tuple[int, ...] = param((0, 1, 2), "Training seeds (comma list).")
    updates: int = param(1000, "Update budget per arm and seed.", minimum=1)
    collect_every: int = param(50, "Policy episode (and lap check) every N updates.", minimum=1)
    max_steps: int = param(TrainCJEPASpec.field_default("max_steps"), "Step limit of the policy's episodes.", minimum=1)
    threads: int = param(TrainCJEPASpec.field_default("threads"), "torch CPU threads per run.", minimum=1)
    spacing: float | None = param(None, TrainCJEPASpec.field_help("spacing"))

    def validate(self) -> TransferStudySpec:
        super().validate()
        if self.data is None:
            raise InputError("--data is required")
        if not self.seeds:
            raise InputError("--seeds is empty")
        return self

    def pretrained_path(self) -> Path:
        from rfwm.infra.model_registry import shipped_model

        return Path(self.pretrained) if self.pretrained is not None else shipped_model("cjepa_carracing")

    def grid(self) -> dict:
        return {
            "kind": "train-cjepa",
            "study": "transfer",
            "fixed": {
                "scenario": "E1",
                "data": [_absolute(self.data)],
                "updates": self.updates,
                "collect_every": self.collect_every,
                "checkpoint_every": self.collect_every,
                "max_steps": self.max_steps,
                "stop_at_lap": True,
                "threads": self.threads,
                "spacing": self.spacing,
            },
            "axes": {"seed": list(self.seeds)},
            "blocks": [
                {"name": "scratch_s{seed}"},
                {"name": "pretrained_s{seed}", "fixed": {"init": _absolute(self.pretrained_path())}},
            ],
        }


def study_grid_text(spec, output: Path, command: str) -> str:
    """The TOML text of a study command's grid (validated ``spec``), to go to ``output/grid.toml``."""
    from rfwm.experiments.sweep.grid import grid_text

    note = f"Written by `rfwm {command}`; the same study: rfwm sweep {Path(output) / 'grid.toml'} -o {output}"
    return grid_text(spec.grid(), note)
