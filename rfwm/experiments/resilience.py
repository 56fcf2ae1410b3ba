"""The adaptive resilience mechanism's offline runs: training the repair VAE on nominal road
masks (``rfwm train-vae``) and calibrating the latent-inconsistency detector on nominal
closed-loop laps (``rfwm calibrate-detector``).

Example::

    train_vae(TrainVAESpec(data=(Path("data/e1_vae_eps"),)), Path("models/vae_e1.pt"))
    cal = calibrate_detector(CalibrateDetectorSpec(seeds=(10, 11)), Path("detector.json"))
    cal["detector"]["threshold"]          # delta = margin x the largest nominal CUSUM statistic
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.experiments.closed_loop import ClosedLoopSpec
from rfwm.experiments.common import check_output_path, seed_param, write_history_csv, write_sidecar
from rfwm.experiments.memory_floors import check_mask_memory
from rfwm.experiments.spec import Spec, param
from rfwm.infra.errors import InputError
from rfwm.resilience.config import DetectorConfig

Progress = Callable[[int], None] | None
PERCENTILES = (50, 90, 99, 99.9, 100)  # of the nominal Delta_t, recorded beside the calibration
LENS_THRESHOLD_RANGE = (0.05, 0.9)  # the lens check's threshold is clipped to this range


# ------------------------------------------------------------------------------------- train-vae


@dataclass(frozen=True)
class TrainVAESpec(Spec):
    """``rfwm train-vae``: the E8 repair VAE on nominal road masks (D_past stored with it)."""

    data: tuple[Path, ...] = param((), "Nominal episode directories from `rfwm collect` (repeatable).")
    frames: int = param(4000, "Observations kept as D_past (stored in the checkpoint) and trained on.", minimum=1)
    epochs: int = param(15, "Training epochs.", minimum=1)
    threads: int = param(1, "torch CPU threads.", minimum=1)
    seed: int = seed_param()

    def validate(self) -> "TrainVAESpec":
        super().validate()
        if not self.data:
            raise InputError("--data: at least one episode directory is required, got none")
        check_mask_memory(self.frames)
        return self


def nominal_masks(data: tuple[Path, ...], frames: int, rng: np.random.Generator) -> np.ndarray:
    """Road masks (N, 64, 64) bool of up to ``frames`` observations drawn from collected episodes."""
    from rfwm.cjepa.replay import load_episode_file
    from rfwm.observation import observation_mask

    files = [f for d in data for f in sorted(Path(d).glob("episode_*.npz"))]
    if not files:
        raise InputError(f"{', '.join(map(str, data))}: no episode_*.npz files (run rfwm collect)")
    masks = np.concatenate([observation_mask(load_episode_file(f)["obs"]) for f in files])
    if len(masks) > frames:
        masks = masks[np.sort(rng.choice(len(masks), size=frames, replace=False))]
    return masks


def train_vae(spec: TrainVAESpec, output: Path, *, progress: Progress = None) -> dict:
    """Train the repair VAE on up to ``spec.frames`` nominal masks. Writes OUTPUT (loadable
    with weights_only=True, D_past inside), OUTPUT.json (config, data, loss, timing),
    OUTPUT_curves.png and OUTPUT_metrics.csv; ``progress(1)`` per epoch. Returns the meta
    stored in the checkpoint (frames, train_s, seconds_per_sample_epoch, pixel_error, final)."""
    import torch

    from rfwm.infra.checkpoints import save_checkpoint
    from rfwm.resilience.vae import MaskVAE, VAEConfig, fit_vae, pack_masks, reconstruction_error, vae_state

    spec.validate()
    check_output_path(output, (".pt",))
    torch.set_num_threads(spec.threads)
    masks = nominal_masks(spec.data, spec.frames, np.random.default_rng(spec.seed))
    torch.manual_seed(spec.seed)
    model = MaskVAE(VAEConfig())
    t0 = time.perf_counter()
    history = fit_vae(
        model, masks, masks, spec.epochs, spec.seed, on_epoch=None if progress is None else (lambda h: progress(1))
    )
    wall = time.perf_counter() - t0
    err = reconstruction_error(model, masks, masks)
    meta = {
        "data": [str(d) for d in spec.data],
        "frames": int(len(masks)),
        "epochs": spec.epochs,
        "seed": spec.seed,
        "train_s": wall,
        "seconds_per_sample_epoch": wall / (len(masks) * spec.epochs),
        "pixel_error": err,
        "final": history[-1],
    }
    output.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(output, vae_state(model, pack_masks(masks), meta))
    write_sidecar(output, "train-vae", spec.to_dict() | {"config": model.cfg.to_dict()}, meta)
    stem = output.with_suffix("")
    write_history_csv(history, Path(f"{stem}_metrics.csv"))
    plot_vae_curves(history, Path(f"{stem}_curves.png"))
    return meta


def plot_vae_curves(history: list[dict], path: Path) -> None:
    """Loss, reconstruction and KL (nats per mask, log scale) over the epochs, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ep = [h["epoch"] for h in history]
    for k in ("loss", "reconstruction", "kl"):
        ax.plot(ep, [h[k] for h in history], marker="o", ms=3, label=k)
    ax.set_xlabel("epoch")
    ax.set_ylabel("nats per mask")
    ax.set_yscale("log")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


# ---------------------------------------------------------------------------- calibrate-detector


@dataclass(frozen=True)
class CalibrateDetectorSpec(Spec):
    """``rfwm calibrate-detector``: mu_0, kappa and delta of the detector and the lens check's
    threshold from nominal E1 closed loops that log Delta_t without adapting."""

    seeds: tuple[int, ...] = param((10, 11, 12, 13), "Nominal E1 runs (not the evaluation seeds).")
    controller: str = param("proposed", "Controller of the nominal runs.", choices=("proposed", "always"))
    window: int = param(DetectorConfig.window, "K, steps of the inconsistency window.", minimum=1)
    slack: float = param(0.75, "CUSUM slack kappa in nominal standard deviations of Delta_t.", minimum=0)
    margin: float = param(1.25, "delta = margin x the largest CUSUM statistic seen in the nominal runs.", minimum=1)
    lens_margin: float = param(
        3.0, "Lens check threshold = margin x the largest hidden core share of the nominal runs.", minimum=1
    )
    runs_dir: Path | None = param(None, "Where the nominal runs go; none: OUTPUT's folder / detector_runs.")
    max_steps: int = param(ClosedLoopSpec.field_default("max_steps"), "Step limit of each nominal run.", minimum=1)
    vae: Path | None = param(
        None, "Repair VAE whose D_past gives the lens check's core pixels; none: the shipped vae_e1."
    )
    spacing: float | None = param(None, ClosedLoopSpec.field_help("spacing"))

    def validate(self) -> "CalibrateDetectorSpec":
        super().validate()
        if not self.seeds:
            raise InputError("--seeds is empty")
        return self


def _trace_columns(path: Path, *keys: str) -> list[np.ndarray]:
    """Columns ``keys`` of a closed-loop trace.csv, as float64 arrays."""
    lines = path.read_text().splitlines()
    cols = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    return [np.array([float(r[cols.index(k)]) for r in rows], dtype=np.float64) for k in keys]


def _nominal_runs(spec: CalibrateDetectorSpec, runs_dir: Path, progress: Progress, atlas_progress):
    """Run the nominal laps; returns their Delta_t and hidden-core-share traces and run rows."""
    from rfwm.experiments.closed_loop import run_closed_loop

    deltas, lens, runs = [], [], []
    for s in spec.seeds:
        loop = ClosedLoopSpec(
            scenario="E1",
            controller=spec.controller,
            seed=s,
            max_steps=spec.max_steps,
            detector_logging=True,
            detector_window=spec.window,
            vae=spec.vae,
            spacing=spec.spacing,
        )
        run_dir = runs_dir / f"{spec.controller}_s{s}"
        m = run_closed_loop(loop, run_dir, progress=progress, atlas_progress=atlas_progress)
        delta, occlusion = _trace_columns(run_dir / "trace.csv", "delta", "occlusion")
        deltas.append(delta)
        lens.append(occlusion)
        runs.append({"seed": s, "lap_completion": m["lap_completion"], "steps": m["steps"]})
    return deltas, lens, runs


def _calibration(spec: CalibrateDetectorSpec, deltas, lens_traces, runs, core: str) -> tuple[dict, dict]:
    """The calibration record from the nominal traces (see :func:`calibrate_detector`) and
    the summary figures beside it (largest nominal CUSUM statistic, median Delta_t)."""
    from rfwm.resilience.inconsistency import cusum

    warmup = DetectorConfig.warmup
    lens = np.concatenate([o[warmup:] for o in lens_traces])
    lens = lens[np.isfinite(lens)]
    judged = np.concatenate([d[warmup:][np.isfinite(d[warmup:])] for d in deltas])
    if judged.size < 2:
        raise InputError("the nominal runs produced too few Delta_t values (too short?)")
    mu0, kappa = float(judged.mean()), float(spec.slack * judged.std())
    peaks = [float(cusum(d, mu0, kappa, warmup).max()) for d in deltas]
    for r, p in zip(runs, peaks):
        r["cusum_max"] = p
    threshold = float(spec.margin * max(max(peaks), 1e-6))
    lens_max = float(lens.max()) if lens.size else 0.0
    lo, hi = LENS_THRESHOLD_RANGE
    lens_threshold = float(min(max(spec.lens_margin * lens_max, lo), hi))
    cfg = DetectorConfig(
        window=spec.window,
        threshold=threshold,
        mu0=mu0,
        kappa=kappa,
        warmup=warmup,
        lens_core=core,
        lens_threshold=lens_threshold,
    )
    lens_p99 = float(np.percentile(lens, 99)) if lens.size else 0.0
    record = {
        "detector": cfg.to_dict(),
        "margin": spec.margin,
        "slack": spec.slack,
        "controller": spec.controller,
        "seeds": list(spec.seeds),
        "runs": runs,
        "nominal_delta": {f"p{q:g}": float(np.percentile(judged, q)) for q in PERCENTILES}
        | {"mean": mu0, "std": float(judged.std())},
        "samples": int(judged.size),
        "lens_check": {"nominal_max": lens_max, "nominal_p99": lens_p99, "margin": spec.lens_margin},
    }
    return record, {"max_cusum": max(peaks), "median_delta": float(np.median(judged))}


def calibrate_detector(
    spec: CalibrateDetectorSpec, output: Path, *, progress: Progress = None, atlas_progress=None
) -> dict:
    """Calibrate the latent-inconsistency detector on nominal E1 laps.

    Runs the closed loop on E1 for each seed with the detector logging Delta_t (no
    adaptation) into ``spec.runs_dir`` (none: OUTPUT's folder / detector_runs). mu_0 is the
    nominal mean of Delta_t (after the detector's warm-up), kappa = slack x its standard
    deviation, delta = margin x the largest CUSUM statistic of the nominal runs; the lens
    check's threshold is lens_margin x its nominal maximum, within 0.05..0.9. Writes OUTPUT
    (.json: the detector config, the nominal statistics and runs) and returns that record
    plus ``max_cusum`` (the largest nominal CUSUM statistic) and ``median_delta``.
    ``progress(1)`` per closed-loop step."""
    from rfwm.experiments.closed_loop import load_detector
    from rfwm.infra.io import save_json

    spec.validate()
    check_output_path(output, (".json",))
    core = load_detector(None, True, spec.window, spec.vae)[0].lens_core
    runs_dir = Path(spec.runs_dir or output.parent / "detector_runs")
    deltas, lens, runs = _nominal_runs(spec, runs_dir, progress, atlas_progress)
    record, summary = _calibration(spec, deltas, lens, runs, core)
    save_json(output, record)
    return record | summary
