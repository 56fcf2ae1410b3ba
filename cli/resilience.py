"""``rfwm train-vae``, ``rfwm calibrate-detector`` and ``rfwm sweep-resilience`` (E7/E8)."""
from __future__ import annotations

import sys
from pathlib import Path

import click
import numpy as np

from rfwm.cli.common import (
    atlas_bar,
    parse_float_list,
    parse_int_list,
    seed_option,
    spec_from_options,
    spec_option,
    user_errors,
    write_sidecar,
)
from rfwm.experiments.resilience import CalibrateDetectorSpec, TrainVAESpec
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError


@click.command("train-vae")
@click.option("--data", "data", type=click.Path(path_type=Path), multiple=True, required=True,
              help=TrainVAESpec.field_help("data"))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="VAE checkpoint .pt.")
@spec_option(TrainVAESpec, "frames")
@spec_option(TrainVAESpec, "epochs")
@spec_option(TrainVAESpec, "threads")
@spec_option(TrainVAESpec, "seed")
@user_errors
def train_vae_cmd(output, **options):
    """Train the E8 repair VAE on nominal road masks; D_past is stored with it.

    Writes OUTPUT (loadable with weights_only=True), OUTPUT.json (config, data, loss,
    timing), OUTPUT_curves.png and OUTPUT_metrics.csv.

    \b
    Example:
      rfwm collect --scenario E1 --controller pid-eps --episodes 4 -o data/e1_vae_eps --seed 200
      rfwm train-vae --data data/e1_vae_eps -o models/vae_e1.pt --seed 0
    """
    from tqdm import tqdm

    from rfwm.experiments.resilience import train_vae

    spec = spec_from_options(TrainVAESpec, options)
    with tqdm(total=spec.epochs, desc="training VAE", unit="epoch") as bar:
        meta = train_vae(spec, output, progress=bar.update)
    click.echo(f"wrote {output}: {meta['frames']} masks, {spec.epochs} epochs in {meta['train_s']:.1f} s, "
               f"pixel error {100 * meta['pixel_error']:.2f}%")


@click.command("calibrate-detector")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=Path("detector_e1.json"), show_default=True,
              help="Calibration JSON (the detector config and the nominal statistics).")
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
@spec_option(CalibrateDetectorSpec, "seed")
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
    with atlas_bar("ray tracing atlas") as atlas, \
            tqdm(total=len(spec.seeds) * spec.max_steps, desc="nominal closed loops", unit="step", file=sys.stderr) as bar:
        r = calibrate_detector(spec, output, progress=bar.update, atlas_progress=atlas)
    d = r["detector"]
    click.echo(f"mu0 = {d['mu0']:.4f}, kappa = {d['kappa']:.4f}, delta = {d['threshold']:.3f} ({spec.margin} x max "
               f"nominal CUSUM {r['max_cusum']:.3f}); Delta_t median {r['median_delta']:.3f}, 99th pct "
               f"{r['nominal_delta']['p99']:.3f}")
    click.echo(f"lens check: nominal max {r['lens_check']['nominal_max']:.3f} -> threshold {d['lens_threshold']:.3f} "
               f"({spec.lens_margin} x max)")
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
