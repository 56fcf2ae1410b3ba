"""``rfwm train-vae``, ``rfwm calibrate-detector`` and ``rfwm sweep-resilience`` (E7/E8)."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import click
import numpy as np

from rfwm.infra.errors import InputError

from rfwm.cli.closed_loop import MODELS, LoopSpec, _load_detector, execute_closed_loop
from rfwm.cli.common import (check_output_path, parse_float_list, parse_int_list, seed_option, user_errors,
                     write_history_csv, write_sidecar)
from rfwm.infra.constants import CONTROL_STEP_S


def nominal_masks(data_dirs, frames: int, rng: np.random.Generator) -> np.ndarray:
    """Road masks (N, 64, 64) of up to ``frames`` observations drawn from collected episodes."""
    from rfwm.cjepa.replay import load_episode_file
    from rfwm.observation import observation_mask
    files = [f for d in data_dirs for f in sorted(Path(d).glob("episode_*.npz"))]
    if not files:
        raise InputError(f"{', '.join(map(str, data_dirs))}: no episode_*.npz files (run rfwm collect)")
    masks = np.concatenate([observation_mask(load_episode_file(f)["obs"]) for f in files])
    if len(masks) > frames:
        masks = masks[np.sort(rng.choice(len(masks), size=frames, replace=False))]
    return masks


@click.command("train-vae")
@click.option("--data", "data_dirs", type=click.Path(path_type=Path), multiple=True, required=True,
              help="Nominal episode directories from `rfwm collect` (repeatable).")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="VAE checkpoint .pt.")
@click.option("--frames", type=int, default=4000, show_default=True,
              help="Observations kept as D_past (stored in the checkpoint) and trained on.")
@click.option("--epochs", type=int, default=15, show_default=True)
@click.option("--threads", type=int, default=1, show_default=True)
@seed_option
@user_errors
def train_vae_cmd(data_dirs, output, frames, epochs, threads, seed):
    """Train the E8 repair VAE on nominal road masks; D_past is stored with it.

    Writes OUTPUT (loadable with weights_only=True), OUTPUT.json (config, data, loss,
    timing), OUTPUT_curves.png and OUTPUT_metrics.csv.

    \b
    Example:
      rfwm collect --scenario E1 --controller pid-eps --episodes 4 -o data/e1_vae_eps --seed 200
      rfwm train-vae --data data/e1_vae_eps -o models/vae_e1.pt --seed 0
    """
    import torch
    from tqdm import tqdm

    from rfwm.infra.checkpoints import save_checkpoint
    from rfwm.resilience.vae import MaskVAE, VAEConfig, fit_vae, pack_masks, reconstruction_error, vae_state

    check_output_path(output, (".pt",))
    if frames < 1 or epochs < 1 or threads < 1:
        raise InputError(f"--frames, --epochs and --threads must be >= 1, got {frames}, {epochs}, {threads}")
    torch.set_num_threads(threads)
    rng = np.random.default_rng(seed)
    masks = nominal_masks(data_dirs, frames, rng)
    torch.manual_seed(seed)
    model = MaskVAE(VAEConfig())
    t0 = time.perf_counter()
    with tqdm(total=epochs, desc="training VAE", unit="epoch") as bar:
        history = fit_vae(model, masks, masks, epochs, seed, on_epoch=lambda h: bar.update(1))
    wall = time.perf_counter() - t0
    err = reconstruction_error(model, masks, masks)
    meta = {"data": [str(d) for d in data_dirs], "frames": int(len(masks)), "epochs": epochs, "seed": seed,
            "train_s": wall, "seconds_per_sample_epoch": wall / (len(masks) * epochs),
            "pixel_error": err, "final": history[-1]}
    output.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(output, vae_state(model, pack_masks(masks), meta))
    write_sidecar(output, "train-vae", {"data": meta["data"], "frames": frames, "epochs": epochs, "seed": seed,
                                        "threads": threads, "config": model.cfg.to_dict()}, meta)
    stem = output.with_suffix("")
    write_history_csv(history, Path(f"{stem}_metrics.csv"))
    _plot_curves(history, Path(f"{stem}_curves.png"))
    click.echo(f"wrote {output}: {len(masks)} masks, {epochs} epochs in {wall:.1f} s, pixel error {100 * err:.2f}%")


def _plot_curves(history: list[dict], path: Path) -> None:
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


@click.command("calibrate-detector")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=MODELS / "detector_e1.json",
              show_default=True, help="Calibration JSON (the detector config and the nominal statistics).")
@click.option("--seeds", default="10,11,12,13", show_default=True, help="Nominal E1 runs (not the evaluation seeds).")
@click.option("--controller", type=click.Choice(("proposed", "always")), default="proposed", show_default=True)
@click.option("--window", type=int, default=5, show_default=True, help="K, steps of the inconsistency window.")
@click.option("--slack", type=float, default=0.75, show_default=True,
              help="CUSUM slack kappa in nominal standard deviations of Delta_t.")
@click.option("--margin", type=float, default=1.25, show_default=True,
              help="delta = margin x the largest CUSUM statistic seen in the nominal runs.")
@click.option("--lens-margin", type=float, default=3.0, show_default=True,
              help="Lens check threshold = margin x the largest hidden core share of the nominal runs.")
@click.option("--runs-dir", type=click.Path(path_type=Path), default=None,
              help="Where the nominal runs go [default: OUTPUT's folder / detector_runs].")
@click.option("--max-steps", type=int, default=4000, show_default=True)
@click.option("--vae", "vae_path", type=click.Path(path_type=Path), default=None,
              help="Repair VAE whose D_past gives the lens check's core pixels [default: models/vae_e1.pt].")
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@seed_option
@user_errors
def calibrate_detector_cmd(output, seeds, controller, window, slack, margin, lens_margin, runs_dir, max_steps, vae_path,
                           spacing, seed):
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
    from rfwm.infra.io import save_json
    from rfwm.resilience.inconsistency import DetectorConfig, cusum

    if window < 1 or not margin >= 1 or not slack >= 0 or not lens_margin >= 1:
        raise InputError(f"--window must be >= 1, --margin and --lens-margin >= 1 and --slack >= 0, got {window}, "
                         f"{margin}, {lens_margin}, {slack}")
    check_output_path(output, (".json",))
    seed_list = parse_int_list(seeds, "seeds")
    runs_dir = Path(runs_dir or output.parent / "detector_runs")
    warmup = DetectorConfig().warmup
    traces, runs = [], []
    for s in seed_list:
        spec = LoopSpec(scenario="E1", controller=controller, seed=s, max_steps=max_steps, detector=True,
                        detector_window=window, vae_path=vae_path, spacing=spacing)
        m = execute_closed_loop(spec, runs_dir / f"{controller}_s{s}")
        traces.append(_trace_column(runs_dir / f"{controller}_s{s}" / "trace.csv", "delta"))
        runs.append({"seed": s, "lap_completion": m["lap_completion"], "steps": m["steps"]})
    lens = np.concatenate([_trace_column(runs_dir / f"{controller}_s{s}" / "trace.csv", "occlusion")[warmup:]
                           for s in seed_list])
    lens = lens[np.isfinite(lens)]
    judged = np.concatenate([d[warmup:][np.isfinite(d[warmup:])] for d in traces])
    if judged.size < 2:
        raise InputError("the nominal runs produced too few Delta_t values (too short?)")
    mu0, kappa = float(judged.mean()), float(slack * judged.std())
    peaks = [float(cusum(d, mu0, kappa, warmup).max()) for d in traces]
    for r, p in zip(runs, peaks):
        r["cusum_max"] = p
    threshold = float(margin * max(max(peaks), 1e-6))
    lens_max = float(lens.max()) if lens.size else 0.0
    lens_threshold = float(min(max(lens_margin * lens_max, 0.05), 0.9))
    core = _load_detector(None, True, window, vae_path)[0].lens_core
    cfg = DetectorConfig(window=window, threshold=threshold, mu0=mu0, kappa=kappa, warmup=warmup,
                         lens_core=core, lens_threshold=lens_threshold)
    result = {"detector": cfg.to_dict(), "margin": margin, "slack": slack, "controller": controller,
              "seeds": list(seed_list), "runs": runs,
              "nominal_delta": {f"p{q:g}": float(np.percentile(judged, q)) for q in (50, 90, 99, 99.9, 100)}
              | {"mean": mu0, "std": float(judged.std())},
              "samples": int(judged.size), "calibration_seed": seed,
              "lens_check": {"nominal_max": lens_max, "nominal_p99": float(np.percentile(lens, 99)) if lens.size else 0.0,
                             "margin": lens_margin}}
    save_json(output, result)
    click.echo(f"mu0 = {mu0:.4f}, kappa = {kappa:.4f}, delta = {threshold:.3f} ({margin} x max nominal CUSUM "
               f"{max(peaks):.3f}); Delta_t median {np.median(judged):.3f}, 99th pct {np.percentile(judged, 99):.3f}")
    click.echo(f"lens check: nominal max {lens_max:.3f} -> threshold {lens_threshold:.3f} ({lens_margin} x max)")
    click.echo(f"wrote {output}")


def _trace_column(path: Path, key: str) -> np.ndarray:
    lines = path.read_text().splitlines()
    cols = lines[0].split(",")
    i = cols.index(key)
    return np.array([float(line.split(",")[i]) for line in lines[1:]], dtype=np.float64)


def _cumulative_reward(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    t = _trace_column(run_dir / "trace.csv", "time_s")
    r = _trace_column(run_dir / "trace.csv", "reward")
    return t, np.cumsum(r)


@click.command("sweep-resilience")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Sweep directory.")
@click.option("--seeds", default="0", show_default=True, help="Closed-loop seeds, e.g. 0,1,2.")
@click.option("--ratios", default="0.05,0.25,1.0", show_default=True, help="E8: data ratios r.")
@click.option("--epochs", "epoch_list", default="1,3,10", show_default=True, help="E8: adaptation epochs E.")
@click.option("--controller", type=click.Choice(("proposed", "always")), default="proposed", show_default=True)
@click.option("--onset", type=int, default=250, show_default=True, help="Step at which E7/E8 start.")
@click.option("--max-steps", type=int, default=4000, show_default=True)
@click.option("--scenarios", default="E7,E8", show_default=True, help="Which of E7, E8 to run.")
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@click.option("--force", is_flag=True, help="Rerun cells that already finished.")
@seed_option
@user_errors
def sweep_resilience_cmd(output, seeds, ratios, epoch_list, controller, onset, max_steps, scenarios, spacing, force,
                         seed):
    """E7 with and without adaptation (HSV re-alignment), and E8 over the r x E grid of the
    VAE repair (plus no adaptation).

    Every cell is a closed-loop run in its own directory (OUTPUT/e7/..., OUTPUT/e8/...),
    run by the `rfwm sweep` engine: finished cells (same options hash) are skipped on a
    rerun. Writes OUTPUT/sweep_config.json, OUTPUT/resilience.json and .csv
    (lap completion, reward, detections, adaptation time measured and modelled,
    interruption), OUTPUT/e7_reward.png (cumulative reward over time, with and without
    adaptation) and OUTPUT/e8_grid.png (recovery and sustainability over r x E).

    \b
    Example:
      rfwm sweep-resilience -o runs/resilience --seeds 0,1 --ratios 0.05,0.25,1 --epochs 1,3,10
    """
    from tqdm import tqdm

    from rfwm.infra.io import atomic_path, save_json

    seed_list = parse_int_list(seeds, "seeds")
    ratio_list = parse_float_list(ratios, "ratios")
    epochs_list = parse_int_list(epoch_list, "epochs")
    which = tuple(s.strip().upper() for s in scenarios.split(",") if s.strip())
    if not which or any(s not in ("E7", "E8") for s in which):
        raise InputError(f"--scenarios must list E7 and/or E8, got {scenarios!r}")
    if any(not 0 < r <= 1 for r in ratio_list) or any(e < 1 for e in epochs_list):
        raise InputError(f"--ratios must be in (0, 1] and --epochs >= 1, got {ratios!r}, {epoch_list!r}")
    from rfwm.experiments.sweep.engine import run_grid
    from rfwm.experiments.sweep.grid import Cell, config_hash

    from rfwm.cli.sweep import prebuild_caches, run_cell

    plan = []                                   # (scenario, adapt, r, E, seed, cell directory name)
    for s in seed_list:
        if "E7" in which:
            for adapt in (False, True):
                plan.append(("E7", adapt, None, None, s, f"e7/{'adapt' if adapt else 'noadapt'}_s{s}"))
        if "E8" in which:
            plan.append(("E8", False, None, None, s, f"e8/noadapt_s{s}"))
            for r in ratio_list:
                for e in epochs_list:
                    plan.append(("E8", True, r, e, s, f"e8/r{r:g}_E{e}_s{s}"))
    cells = []
    for sc, adapt, r, e, s, name in plan:
        config = {"scenario": sc, "controller": controller, "seed": s, "max_steps": max_steps, "onset": onset,
                  "adapt": adapt, "mode": "hsv" if sc == "E7" else "vae", "ratio": r, "epochs": e,
                  "spacing": spacing}
        config = {k: v for k, v in config.items() if v is not None}
        cells.append(Cell(name, config, config_hash("closed-loop", config)))
        if force:
            (cells[-1].directory(output) / "cell.json").unlink(missing_ok=True)
    prebuild_caches(cells)
    with tqdm(total=len(cells), desc="resilience sweep", unit="run") as bar:
        def update(status):
            bar.n = sum(st.state in ("done", "skipped", "failed") for st in status.values())
            bar.refresh()
        status = run_grid(cells, output, run_cell, "closed-loop", workers=1, retries=0, on_update=update)
    failed = [st for st in status.values() if st.state == "failed"]
    if failed:
        for st in failed:
            click.echo(f"failed: {st.name}: {st.error}", err=True)
        sys.exit(1)
    rows = []
    for (sc, adapt, r, e, s, name), c in zip(plan, cells):
        m = status[c.name].metrics
        res = m.get("resilience") or {}
        first = res.get("first_adaptation") or {}
        rows.append({"scenario": sc, "adapt": adapt, "ratio": r, "epochs": e, "seed": s,
                     "run": str(c.directory(output)),
                     "lap_completion": m["lap_completion"], "completion_time_s": m["completion_time_s"],
                     "total_reward": m["total_reward"], "termination": m["termination"],
                     "detections": res.get("detections"), "adaptations": res.get("adaptations"),
                     "first_detection_step": res.get("first_detection_step"),
                     "detection_delay_steps": None if res.get("first_detection_step") is None
                     else res["first_detection_step"] - onset,
                     "adaptation_wall_s": res.get("adaptation_wall_s"),
                     "adaptation_modelled_s": first.get("adaptation_modelled_s"),
                     "interruption_steps": res.get("interruption_steps"),
                     "hsv": first.get("theta") if sc == "E7" else None})
    output.mkdir(parents=True, exist_ok=True)
    save_json(output / "resilience.json", {"onset": onset, "controller": controller, "rows": rows})
    keys = list(rows[0].keys())
    with atomic_path(output / "resilience.csv") as tmp:
        tmp.write_text(",".join(keys) + "\n" + "\n".join(
            ",".join("" if row[k] is None else str(row[k]).replace(",", ";") for k in keys) for row in rows) + "\n")
    if "E7" in which:
        _plot_e7(output, seed_list, onset)
    if "E8" in which:
        _plot_e8(output, rows, ratio_list, epochs_list, onset)
    write_sidecar(output / "sweep_config", "sweep-resilience",
                  {"seeds": list(seed_list), "ratios": list(ratio_list), "epochs": list(epochs_list),
                   "controller": controller, "onset": onset, "max_steps": max_steps, "scenarios": list(which),
                   "spacing": spacing, "seed": seed}, {"runs": len(rows)})
    for row in rows:
        tag = f"{row['scenario']} {'adapt' if row['adapt'] else 'no adapt'}" + \
            (f" r={row['ratio']:g} E={row['epochs']}" if row["ratio"] is not None else "") + f" seed {row['seed']}"
        click.echo(f"{tag}: lap {100 * row['lap_completion']:.0f}% ({row['termination']}), reward "
                   f"{row['total_reward']:.1f}, detections {row['detections']}, adaptation "
                   f"{row['adaptation_wall_s'] or 0:.2f} s")
    click.echo(f"wrote {output / 'resilience.json'}")


def _plot_e7(output: Path, seeds, onset: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    fig, ax = plt.subplots(figsize=(8, 4))
    for adapt, colour in ((False, "tab:red"), (True, "tab:blue")):
        for i, s in enumerate(seeds):
            t, cum = _cumulative_reward(output / "e7" / f"{'adapt' if adapt else 'noadapt'}_s{s}")
            ax.plot(t, cum, c=colour, lw=1.2, alpha=0.8,
                    label=("with adaptation" if adapt else "without adaptation") if i == 0 else None)
    ax.axvline(onset * CONTROL_STEP_S, c="k", ls="--", lw=0.8, label="illumination change")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cumulative reward")
    ax.set_title("E7: reward under an illumination change")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, output / "e7_reward.png")
    plt.close(fig)


def _plot_e8(output: Path, rows: list[dict], ratios, epochs, onset: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    grid = [r for r in rows if r["scenario"] == "E8" and r["adapt"]]
    lap = np.full((len(ratios), len(epochs)), np.nan)
    adapt_s = np.full_like(lap, np.nan)
    laps_done = {}
    for i, r in enumerate(ratios):
        for j, e in enumerate(epochs):
            sel = [g for g in grid if g["ratio"] == r and g["epochs"] == e]
            if sel:
                lap[i, j] = np.mean([g["lap_completion"] for g in sel])
                adapt_s[i, j] = np.mean([g["adaptation_modelled_s"] or 0.0 for g in sel])
                laps_done[i, j] = f"{sum(g['lap_completion'] >= 1 for g in sel)}/{len(sel)} laps"
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, data, title, cmap in ((axes[0], 100 * lap, "lap completion (%, mean over seeds)", "RdYlGn"),
                                  (axes[1], adapt_s, "adaptation time per adaptation, modelled (s)", "viridis")):
        im = ax.imshow(data, cmap=cmap, origin="lower", aspect="auto")
        ax.set_xticks(range(len(epochs)), [str(e) for e in epochs])
        ax.set_yticks(range(len(ratios)), [f"{r:g}" for r in ratios])
        ax.set_xlabel("epochs E")
        ax.set_ylabel("data ratio r")
        ax.set_title(title, fontsize=9)
        for (i, j), v in np.ndenumerate(data):
            if np.isfinite(v):
                text = f"{v:.2f}" if data is adapt_s else f"{v:.0f}\n{laps_done[i, j]}"
                ax.text(j, i, text, ha="center", va="center", fontsize=8)
        fig.colorbar(im, ax=ax)
    ax = axes[2]
    for g in [r for r in rows if r["scenario"] == "E8"]:
        t, cum = _cumulative_reward(Path(g["run"]))
        label = "no adaptation" if not g["adapt"] else f"r={g['ratio']:g}, E={g['epochs']}"
        ax.plot(t, cum, lw=1, label=label if g["seed"] == rows[0]["seed"] else None,
                c="k" if not g["adapt"] else None, ls="--" if not g["adapt"] else "-")
    ax.axvline(onset * CONTROL_STEP_S, c="k", ls=":", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cumulative reward")
    ax.set_title("E8: reward over time", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    save_figure(fig, output / "e8_grid.png")
    plt.close(fig)
