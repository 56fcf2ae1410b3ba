"""``rfwm closed-loop`` and ``rfwm report``."""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import click
import numpy as np

from rfwm.infra.errors import InputError

from rfwm.cli.common import seed_option, user_errors, write_sidecar

MODELS = Path(__file__).resolve().parent.parent / "models"
METRIC_KEYS = ("completion_time_s", "total_reward", "uplink_rounds", "uplink_energy_J", "uplink_latency_ms",
               "downlink_latency_ms", "lap_completion")


def _plot_run(scene, trace: dict, path_map: Path, path_power: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    from rfwm.sim_bridge.scene.plots import draw_scene

    fig, ax = plt.subplots(figsize=(8, 6.5))
    draw_scene(ax, scene)
    rho = trace["rho"].astype(bool)
    ax.scatter(trace["x"][rho], trace["y"][rho], s=2, c="tab:blue", zorder=6, label="transmitted")
    ax.scatter(trace["x"][~rho], trace["y"][~rho], s=5, c="tab:orange", zorder=7,   # on top: where it imagined
               label=f"skipped, imagined ({int((~rho).sum())} of {rho.size} steps)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, path_map)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    t = trace["time_s"]
    axes[0].plot(t, trace["p"], "k", lw=1, label="needed power p_t")
    if np.isfinite(trace["p_hat_1"]).any():
        axes[0].plot(t, trace["p_hat_1"], lw=0.8, label="W-JEPA p_hat(t | t-1)")
    axes[0].scatter(t[rho], trace["p"][rho], s=4, c="tab:blue", zorder=5, label="uplink")
    axes[0].set_yscale("log")
    axes[0].set_ylabel("power (W)")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, np.cumsum(trace["energy_J"]) * 1e3, c="tab:green")
    axes[1].set_ylabel("uplink energy (mJ)")
    axes[1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path_power)
    plt.close(fig)


@dataclasses.dataclass
class LoopSpec:
    """Everything one closed-loop run depends on (what ``config.json`` records)."""
    scenario: str = "E1"
    carrier: float | None = None
    controller: str = "proposed"
    kind: str = "csi"
    laps: int = 1
    max_steps: int = 4000
    min_skips: int | None = None
    max_skips: int | None = None
    losses: int = 0
    loss_start: int = 380
    cjepa_path: Path | None = None
    wjepa_path: Path | None = None
    dqn_path: Path | None = None
    spacing: float | None = None
    vit_path: Path | None = None
    seed: int = 0
    adapt: bool = True
    mode: str = "auto"
    ratio: float | None = None
    epochs: int | None = None
    onset: int = 250
    vae_path: Path | None = None
    detector_path: Path | None = None
    detector: bool = False              # log Delta_t without adapting, delta = inf (calibration)
    detector_window: int = 5            # K while calibrating


def _load_detector(path: Path | None, calibrating: bool, window: int = 5, vae_path: Path | None = None):
    """The detector config: calibrating, one that logs Delta_t and the lens check (its core
    map from the VAE's D_past, ``vae_path`` or models/vae_e1.pt) and never fires; else the
    calibration at ``path`` (default models/detector_e1.json)."""
    from rfwm.resilience.inconsistency import DetectorConfig
    path = Path(path or MODELS / "detector_e1.json")
    if calibrating:            # log Delta_t and the lens check, never fire
        from rfwm.resilience.lens import core_pixels, pack_core
        from rfwm.resilience.vae import load_vae
        past = load_vae(Path(vae_path or MODELS / "vae_e1.pt"))[1]
        return DetectorConfig(window=window, threshold=float("inf"),
                              lens_core=pack_core(core_pixels(past.mean(axis=0)))), None
    if not path.exists():
        raise InputError(f"{path}: no detector calibration (run: rfwm calibrate-detector -o {path})")
    try:
        d = json.loads(path.read_text())["detector"]
        if d.get("alpha") is not None:
            d["alpha"] = tuple(d["alpha"])
        cfg = DetectorConfig(**d)
        cfg.weights()
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a detector calibration ({type(exc).__name__}: {exc})") from None
    return cfg, str(path)


def _plot_resilience(trace: dict, threshold: float, events: list[dict], onset: int | None, path: Path,
                     title: str, lens_threshold: float = float("inf")) -> None:
    """Delta_t, the detector's statistic against delta, the lens check, detections /
    adaptations and reward."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    from rfwm.infra.constants import CONTROL_STEP_S

    t = trace["time_s"]
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    axes[0].plot(t, trace["delta"], lw=0.7, c="tab:purple")
    axes[0].set_ylabel("Delta_t")
    axes[1].plot(t, trace["detector_stat"], lw=0.9, c="tab:blue", label="CUSUM statistic")
    if np.isfinite(threshold):
        axes[1].axhline(threshold, c="tab:red", ls="--", lw=0.8, label="threshold delta")
    axes[1].set_ylabel("detector")
    if "occlusion" in trace and np.isfinite(trace["occlusion"]).any():
        lens = axes[1].twinx()
        lens.plot(t, trace["occlusion"], lw=0.8, c="tab:brown", label="lens check: hidden core share")
        if np.isfinite(lens_threshold):
            lens.axhline(lens_threshold, c="tab:brown", ls="--", lw=0.8)
        lens.set_ylim(0, 1)
        lens.set_ylabel("lens check")
        lens.legend(fontsize=8, loc="upper right")
    axes[2].plot(t, np.cumsum(trace["reward"]), c="k", lw=1)
    axes[2].fill_between(t, 0, 1, where=trace["adapting"] > 0, color="tab:orange", alpha=0.3,
                         transform=axes[2].get_xaxis_transform(), label="braking while adapting")
    axes[2].set_ylabel("cumulative reward")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        if onset is not None:
            ax.axvline(onset * CONTROL_STEP_S, c="k", ls=":", lw=0.8)
        for e in events:
            ax.axvline(e["step"] * CONTROL_STEP_S, c="tab:green" if e["action"] != "none" else "tab:gray",
                       lw=0.8, alpha=0.8)
    axes[1].legend(fontsize=8, loc="upper left")
    axes[2].legend(fontsize=8, loc="upper left")
    fig.suptitle(f"{title} (dotted: onset; green: adaptation; gray: detection only)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def execute_closed_loop(spec: LoopSpec, output: Path, progress: bool = True, overlap: bool = True) -> dict:
    """Run one closed loop and write OUTPUT/{config.json, metrics.json, trace.csv,
    trajectory.png, power.png}; returns the metrics. ``overlap``: the proposed
    controller's imagination runs on a second thread during the physics step (same
    results; see :class:`rfwm.experiments.loop.LatentController`)."""
    import torch
    from tqdm import tqdm

    from rfwm.infra.io import atomic_path, save_json
    from rfwm.link.model import LinkConfig
    from rfwm.link.scheduling import PredictiveScheduler, SchedulerConfig
    from rfwm.infra.constants import CONTROL_STEP_S
    from rfwm.experiments.loop import (HoldingController, LatentController, LossSchedule, env_scenario,
                                        power_prediction_error, run_closed_loop, visual_perturbation)

    from rfwm.cli.world import _make_env

    torch.set_num_threads(1)
    s = spec
    if s.laps < 1 or s.max_steps < 1:
        raise InputError(f"--laps and --max-steps must be >= 1, got {s.laps}, {s.max_steps}")
    if s.losses < 0 or s.loss_start < 0:
        raise InputError(f"--losses and --loss-start must be >= 0, got {s.losses}, {s.loss_start}")
    sc_key = s.scenario.strip().upper()
    base = env_scenario(sc_key)
    losses = 5 if sc_key == "E6" and s.losses == 0 else s.losses
    perturbation = visual_perturbation(sc_key, s.onset)
    sched_cfg = SchedulerConfig(**{k: v for k, v in (("min_skips", s.min_skips), ("max_skips", s.max_skips))
                                   if v is not None}).validate()
    models = {}
    resilience_cfg = make_resilience = None
    if s.controller in ("proposed", "always") and (perturbation.kind != "none" or s.detector):
        make_resilience, resilience_cfg = _prepare_resilience(s, models)
    env = _make_env(base, s.carrier, "pid" if s.controller == "pid" else "pid-discrete", s.max_steps, s.spacing,
                    laps=s.laps, perturbation=perturbation)
    if s.controller in ("proposed", "always"):
        from rfwm.cjepa.trainer import model_from_checkpoint
        cjepa_path = Path(s.cjepa_path or MODELS / "cjepa_e1.pt")
        cj = model_from_checkpoint(cjepa_path)[0]
        models["cjepa"] = str(cjepa_path)
        if s.controller == "proposed":
            from rfwm.wjepa.model_io import load_wjepa
            wjepa_path = Path(s.wjepa_path or MODELS / f"wjepa_{s.kind}.pt")
            wj = load_wjepa(wjepa_path)
            models["wjepa"] = str(wjepa_path)
            ctrl = LatentController(cj, wj, PredictiveScheduler(sched_cfg), overlap=overlap)
        else:
            ctrl = LatentController(cj)
        if make_resilience is not None:
            ctrl.attach_resilience(lambda agent: make_resilience(agent, env.theta))
    elif s.controller == "dqn":
        from rfwm.baselines.dqn import load_dqn
        dqn_path = Path(s.dqn_path or MODELS / "dqn_e1.pt")
        ctrl = HoldingController("dqn", env, load_dqn(dqn_path))
        models["dqn"] = str(dqn_path)
    elif s.controller == "vit":
        from rfwm.baselines.vit import load_vit
        from rfwm.experiments.loop import TokenController
        vit_path = Path(s.vit_path or MODELS / "vit_e1.pt")
        ctrl = TokenController(load_vit(vit_path)[0])
        models["vit"] = str(vit_path)
    else:
        ctrl = HoldingController("pid", env)
    output.mkdir(parents=True, exist_ok=True)
    config = {"scenario": sc_key, "env_scenario": base, "carrier": s.carrier, "controller": s.controller,
              "repr": s.kind if s.controller == "proposed" else None, "laps": s.laps, "max_steps": s.max_steps,
              "scheduler": sched_cfg.to_dict() if s.controller == "proposed" else None,
              "losses": LossSchedule(s.loss_start, losses).to_dict(), "models": models, "seed": s.seed,
              "spacing": s.spacing, "link": dataclasses.asdict(LinkConfig()),
              "perturbation": perturbation.to_dict(), "resilience": resilience_cfg}
    save_json(output / "config.json", config)
    t0 = time.perf_counter()
    with tqdm(total=s.max_steps, desc=f"closed loop {sc_key} {s.controller}", unit="step", file=sys.stderr,
              disable=not progress) as bar:
        out = run_closed_loop(env, ctrl, s.seed, s.max_steps, LossSchedule(s.loss_start, losses),
                              on_step=lambda t: bar.update(1))
    wall = time.perf_counter() - t0
    m = out["metrics"]
    m["wall_s"] = wall
    m["realtime_factor"] = m["steps"] * CONTROL_STEP_S / wall
    m["overlap"] = bool(getattr(ctrl, "overlap", False) and s.controller == "proposed")
    m["power_prediction_L1_W"] = power_prediction_error(out["trace"])
    m["scenario"], m["controller"], m["repr"], m["seed"] = sc_key, s.controller, config["repr"], s.seed
    m["losses"] = losses
    m["loss_start"] = s.loss_start if losses else None
    m["max_skips"] = sched_cfg.max_skips if s.controller == "proposed" else None
    m["min_skips"] = sched_cfg.min_skips if s.controller == "proposed" else None
    if perturbation.kind != "none":
        m["perturbation_onset_step"] = s.onset
        m["adapt"] = bool(resilience_cfg and resilience_cfg["adapt"])
    if getattr(ctrl, "resilience", None) is not None:
        m["resilience"] = ctrl.resilience.summary()
        m["resilience"]["events"] = ctrl.resilience.events
    tr = out["trace"]
    keys = list(tr.keys())
    with atomic_path(output / "trace.csv") as tmp:
        lines = [",".join(keys + ["reason"])]
        for i in range(len(tr["reward"])):
            lines.append(",".join(f"{tr[k][i]:.6g}" for k in keys) + f",{out['reasons'][i]}")
        tmp.write_text("\n".join(lines) + "\n")
    title = f"{sc_key} {s.controller}" + (f" ({s.kind})" if s.controller == "proposed" else "") + f", seed {s.seed}"
    if perturbation.kind != "none":
        title += ", adaptation " + ("on" if m["adapt"] else "off")
    _plot_run(env.scene, tr, output / "trajectory.png", output / "power.png", title)
    if getattr(ctrl, "resilience", None) is not None:
        dcfg = ctrl.resilience.detector_cfg
        _plot_resilience(tr, dcfg.threshold, ctrl.resilience.events, s.onset if perturbation.kind != "none" else None,
                         output / "resilience.png", title, dcfg.lens_threshold)
    save_json(output / "metrics.json", m)       # last: its presence marks a finished run
    env.close()
    m["_title"] = title
    return m


def _prepare_resilience(s: LoopSpec, models: dict):
    """Validated resilience config, detector and VAE (before the world is built); returns
    (make(agent, theta), the config record)."""
    from rfwm.resilience.mechanism import AdaptiveResilience, ResilienceConfig
    from rfwm.resilience.vae import load_vae

    base = ResilienceConfig()
    cfg = ResilienceConfig(adapt=s.adapt and not s.detector, mode=s.mode,
                           ratio=base.ratio if s.ratio is None else s.ratio,
                           epochs=base.epochs if s.epochs is None else s.epochs, seed=s.seed).validate()
    det_cfg, det_path = _load_detector(s.detector_path, s.detector, s.detector_window, s.vae_path)
    vae = past = None
    rate = 0.0
    if cfg.adapt and cfg.mode in ("auto", "vae"):
        vae_path = Path(s.vae_path or MODELS / "vae_e1.pt")
        vae, past, meta = load_vae(vae_path)
        rate = float(meta.get("seconds_per_sample_epoch", 0.0))
        models["vae"] = str(vae_path)
    if det_path:
        models["detector"] = det_path
    def make(agent, theta):
        return AdaptiveResilience(agent, theta, det_cfg, cfg, vae, past, vae_seconds_per_sample_epoch=rate)

    return make, {**cfg.to_dict(), "seconds_per_sample_epoch": cfg.seconds_per_sample_epoch or rate,
                  "detector": det_cfg.to_dict()}


@click.command("closed-loop")
@click.option("--scenario", default="E1", show_default=True,
              help="E1 nominal, E2 scatterers, E3 AP handover, E4 carrier (--carrier 1.9e9|2.6e9), "
                   "E5 representations (--repr), E6 forced consecutive uplink losses (--losses), "
                   "E7 illumination change, E8 mud on the camera (from --onset).")
@click.option("--carrier", type=float, default=None, help="Carrier in Hz (E4: 1.9e9 or 2.6e9).")
@click.option("--controller", type=click.Choice(("proposed", "always", "dqn", "pid", "vit")), default="proposed",
              show_default=True, help="proposed: C-JEPA + W-JEPA + predictive scheduler; always: C-JEPA sending "
                                      "every step; dqn / pid: image every step; vit: ViT tokens every step, "
                                      "predicted tokens when an uplink is lost.")
@click.option("--repr", "kind", type=click.Choice(("csi", "spectrogram", "pi")), default="csi", show_default=True,
              help="W-JEPA representation (proposed controller).")
@click.option("--laps", type=int, default=1, show_default=True)
@click.option("--max-steps", type=int, default=4000, show_default=True, help="Step limit (35 ms each).")
@click.option("--min-skips", type=int, default=None, help="Scheduler: skips after each uplink [default: SchedulerConfig].")
@click.option("--max-skips", type=int, default=None, help="Scheduler: most consecutive skips [default: SchedulerConfig].")
@click.option("--losses", type=int, default=0, show_default=True, help="E6: consecutive uplink attempts lost.")
@click.option("--loss-start", type=int, default=380, show_default=True,
              help="E6: step at which the losses start (380: just before the first bend of the E1 lap).")
@click.option("--adapt/--no-adapt", default=True, show_default=True,
              help="E7/E8: adaptive resilience on, or detect and log only.")
@click.option("--mode", type=click.Choice(("auto", "hsv", "vae")), default="auto", show_default=True,
              help="Adaptation on detection: auto = HSV re-alignment, VAE repair if that does not restore consistency.")
@click.option("--ratio", type=float, default=None, help="E8: VAE adaptation data ratio r = |D|/|D_past| [default: 0.5].")
@click.option("--epochs", type=int, default=None, help="E8: VAE adaptation epochs E [default: 5].")
@click.option("--onset", type=int, default=250, show_default=True, help="E7/E8: step at which the perturbation starts.")
@click.option("--vae", "vae_path", type=click.Path(path_type=Path), default=None, help="[default: models/vae_e1.pt]")
@click.option("--detector", "detector_path", type=click.Path(path_type=Path), default=None,
              help="Detector calibration JSON [default: models/detector_e1.json].")
@click.option("--cjepa", "cjepa_path", type=click.Path(path_type=Path), default=None, help="[default: shipped]")
@click.option("--wjepa", "wjepa_path", type=click.Path(path_type=Path), default=None,
              help="[default: models/wjepa_<repr>.pt]")
@click.option("--dqn", "dqn_path", type=click.Path(path_type=Path), default=None, help="[default: models/dqn_e1.pt]")
@click.option("--vit", "vit_path", type=click.Path(path_type=Path), default=None, help="[default: models/vit_e1.pt]")
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@click.option("--overlap/--no-overlap", default=True, show_default=True,
              help="Proposed controller: imagine the next forecast on a second CPU thread while the robot's physics "
                   "step runs (identical results, ~15 % faster on 2 cores). Turn off when several runs share the CPUs.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Run directory.")
@seed_option
@user_errors
def closed_loop_cmd(scenario, carrier, controller, kind, laps, max_steps, min_skips, max_skips, losses, loss_start,
                    adapt, mode, ratio, epochs, onset, vae_path, detector_path, cjepa_path, wjepa_path, dqn_path,
                    vit_path, spacing, overlap, output, seed):
    """Run the synchronized closed loop: robot, ray-traced channel, remote controller, link.

    Writes OUTPUT/metrics.json (completion_time_s, total_reward, uplink_rounds,
    uplink_energy_J, uplink_latency_ms, downlink_latency_ms, lap_completion, ...; under
    E7/E8 also the detections and adaptations), OUTPUT/trace.csv (per step: pose, rho, p,
    p_hat, reward, action, energy, latencies, Delta_t), OUTPUT/trajectory.png (path
    coloured by rho), OUTPUT/power.png, OUTPUT/resilience.png (E7/E8: Delta_t, the
    detector statistic, detections, adaptations, reward) and OUTPUT/config.json.

    \b
    Examples:
      rfwm closed-loop --scenario E1 --controller proposed -o runs/e1/proposed_s0
      rfwm closed-loop --scenario E3 --controller dqn --seed 1 -o runs/e3/dqn_s1
      rfwm closed-loop --scenario E4 --carrier 2.6e9 --controller pid -o runs/e4_26/pid_s0
      rfwm closed-loop --scenario E6 --losses 10 -o runs/e6/proposed_k10
      rfwm closed-loop --scenario E6 --losses 10 --controller vit -o runs/e6/vit_k10
      rfwm closed-loop --scenario E7 --adapt -o runs/e7/adapt_s0
      rfwm closed-loop --scenario E8 --ratio 0.5 --epochs 5 -o runs/e8/r05_e5
    """
    spec = LoopSpec(scenario, carrier, controller, kind, laps, max_steps, min_skips, max_skips, losses, loss_start,
                    cjepa_path, wjepa_path, dqn_path, spacing, vit_path, seed, adapt, mode, ratio, epochs, onset,
                    vae_path, detector_path)
    m = execute_closed_loop(spec, output, overlap=overlap)
    done = f"lap in {m['completion_time_s']:.1f} s" if m["completion_time_s"] else \
        f"{100 * m['lap_completion']:.0f}% of the lap ({m['termination']})"
    extra = ""
    if "resilience" in m:
        r = m["resilience"]
        extra = f"; {r['detections']} detection(s), {r['adaptations']} adaptation(s)"
    click.echo(f"{m['_title']}: {done}; reward {m['total_reward']:.1f}; {m['uplink_rounds']} uplinks, "
               f"{1e3 * m['uplink_energy_J']:.3f} mJ; {m['realtime_factor']:.1f}x real time{extra}")
    click.echo(f"wrote {output / 'metrics.json'}")


def _mean_std(vals):
    v = [x for x in vals if x is not None]
    if not v:
        return None, None, 0
    return float(np.mean(v)), float(np.std(v)), len(v)


def _fmt(mean, std, digits=3):
    if mean is None:
        return "—"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


@click.command("report")
@click.argument("runs", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Report directory.")
@seed_option
@user_errors
def report_cmd(runs, output, seed):
    """Paper-style tables (mean ± std over seeds) and figures from closed-loop run directories.

    Scans RUNS recursively for metrics.json (+ config.json) and groups runs by scenario,
    carrier, controller, representation and forced losses. Writes OUTPUT/report.md (E1
    overall performance; E3 lap completion; E2/E4 completion time and energy; E5
    representations; E6 reward vs consecutive losses), OUTPUT/summary.csv,
    OUTPUT/summary.json and OUTPUT/energy_time.png.

    \b
    Example:
      rfwm report runs/ -o report/
    """
    from rfwm.infra.io import atomic_path, save_json

    from rfwm.link.scheduling import SchedulerConfig

    default = SchedulerConfig()
    files = sorted(Path(runs).rglob("metrics.json"))
    if not files:
        raise InputError(f"{runs}: no metrics.json found below it")
    groups: dict[tuple, list[dict]] = {}
    for f in files:
        try:
            m = json.loads(f.read_text())
            cfg = json.loads((f.parent / "config.json").read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{f}: unreadable run ({type(exc).__name__}); every run needs metrics.json and config.json") from None
        if "controller" not in m:
            continue
        sched = None
        sc = cfg.get("scheduler") or {}
        if sc and (sc.get("max_skips"), sc.get("min_skips")) != (default.max_skips, default.min_skips):
            sched = f"skips {sc.get('min_skips')}-{sc.get('max_skips')}"
        res = cfg.get("resilience") or {}
        if "adapt" in m:                    # E7/E8: adaptation on/off (and the VAE's r, E) are separate rows
            sched = "adapt" if m["adapt"] else "no adapt"
            if m["adapt"] and m["scenario"] == "E8":
                sched += f" r={res.get('ratio')} E={res.get('epochs')}"
        key = (m["scenario"], cfg.get("carrier"), m["controller"], m.get("repr"), m.get("losses", 0), sched)
        groups.setdefault(key, []).append(m)
    if not groups:
        raise InputError(f"{runs}: no closed-loop metrics.json found")
    rows = []
    for key, ms in sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        row = {"scenario": key[0], "carrier": key[1], "controller": key[2], "repr": key[3], "losses": key[4],
               "scheduler": key[5], "runs": len(ms)}
        for k in METRIC_KEYS:
            mean, std, n = _mean_std([m.get(k) for m in ms])
            row[k] = mean
            row[k + "_std"] = std
            row[k + "_n"] = n
        rows.append(row)
    output.mkdir(parents=True, exist_ok=True)
    save_json(output / "summary.json", {"runs": str(runs), "rows": rows})
    cols = ["scenario", "carrier", "controller", "repr", "losses", "scheduler", "runs"] + \
        [c for k in METRIC_KEYS for c in (k, k + "_std")]
    with atomic_path(output / "summary.csv") as tmp:
        tmp.write_text(",".join(cols) + "\n" + "\n".join(
            ",".join("" if r[c] is None else str(r[c]) for c in cols) for r in rows) + "\n")

    def name(r):
        extra = ", ".join(x for x in (r["repr"], r["scheduler"]) if x)
        return r["controller"] + (f" ({extra})" if extra else "")

    md = [f"# Closed-loop report\n\nFrom {len(files)} run(s) under `{runs}`; mean ± std over seeds "
          "(completion time over the runs that completed the lap, n given).\n"]
    e1 = [r for r in rows if r["scenario"] == "E1" and not r["losses"]]
    if e1:
        md.append("## E1 overall performance\n\n| controller | runs | completion time (s) | reward | uplink rounds | "
                  "uplink energy (mJ) | uplink latency (ms) | downlink latency (ms) | lap completion |\n"
                  "|---|---|---|---|---|---|---|---|---|")
        for r in e1:
            md.append(f"| {name(r)} | {r['runs']} | {_fmt(r['completion_time_s'], r['completion_time_s_std'], 2)} "
                      f"(n={r['completion_time_s_n']}) | {_fmt(r['total_reward'], r['total_reward_std'], 1)} | "
                      f"{_fmt(r['uplink_rounds'], r['uplink_rounds_std'], 0)} | "
                      f"{_fmt(_scale(r['uplink_energy_J']), _scale(r['uplink_energy_J_std']), 3)} | "
                      f"{_fmt(r['uplink_latency_ms'], r['uplink_latency_ms_std'], 4)} | "
                      f"{_fmt(r['downlink_latency_ms'], r['downlink_latency_ms_std'], 5)} | "
                      f"{_fmt(r['lap_completion'], r['lap_completion_std'], 2)} |")
        md.append("")
    for sc, title in (("E2", "E2 additional scatterers"), ("E3", "E3 AP handover"), ("E4", "E4 carrier shift"),
                      ("E5", "E5 representations in the loop"), ("E7", "E7 illumination change"),
                      ("E8", "E8 mud on the camera")):
        sel = [r for r in rows if r["scenario"] == sc]
        if not sel:
            continue
        md.append(f"## {title}\n\n| controller | carrier | runs | lap completion (%) | completion time (s) | "
                  "uplink energy (mJ) | reward |\n|---|---|---|---|---|---|---|")
        for r in sel:
            lc = None if r["lap_completion"] is None else 100 * r["lap_completion"]
            lcs = None if r["lap_completion_std"] is None else 100 * r["lap_completion_std"]
            md.append(f"| {name(r)} | {r['carrier'] or 'default'} | {r['runs']} | {_fmt(lc, lcs, 1)} | "
                      f"{_fmt(r['completion_time_s'], r['completion_time_s_std'], 2)} | "
                      f"{_fmt(_scale(r['uplink_energy_J']), _scale(r['uplink_energy_J_std']), 3)} | "
                      f"{_fmt(r['total_reward'], r['total_reward_std'], 1)} |")
        md.append("")
    e6 = [r for r in rows if r["losses"]]
    if e6:
        md.append("## E6 consecutive uplink losses\n\n| controller | k | runs | reward | lap completion |\n|---|---|---|---|---|")
        for r in sorted(e6, key=lambda r: (name(r), r["losses"])):
            md.append(f"| {name(r)} | {r['losses']} | {r['runs']} | {_fmt(r['total_reward'], r['total_reward_std'], 1)} | "
                      f"{_fmt(r['lap_completion'], r['lap_completion_std'], 2)} |")
        md.append("")
    with atomic_path(output / "report.md") as tmp:
        tmp.write_text("\n".join(md) + "\n")
    _plot_report(rows, output / "energy_time.png")
    write_sidecar(output / "report", "report", {"runs": str(runs), "seed": seed}, {"groups": len(rows)})
    click.echo("\n".join(md))
    click.echo(f"wrote {output / 'report.md'}")


def _scale(v):
    return None if v is None else 1e3 * v


def _plot_report(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    labels = [f"{r['scenario']}{'' if not r['carrier'] else ' ' + str(r['carrier'])}\n{r['controller']}"
              f"{'' if not r['repr'] else ' ' + r['repr']}{'' if not r['losses'] else ' k=' + str(r['losses'])}"
              for r in rows]
    x = np.arange(len(rows))
    e = [0 if r["uplink_energy_J"] is None else 1e3 * r["uplink_energy_J"] for r in rows]
    es = [0 if r["uplink_energy_J_std"] is None else 1e3 * r["uplink_energy_J_std"] for r in rows]
    axes[0].bar(x, e, yerr=es, color="tab:green")
    axes[0].set_ylabel("uplink energy per run (mJ)")
    t = [0 if r["completion_time_s"] is None else r["completion_time_s"] for r in rows]
    ts = [0 if r["completion_time_s_std"] is None else r["completion_time_s_std"] for r in rows]
    axes[1].bar(x, t, yerr=ts, color="tab:blue")
    axes[1].set_ylabel("completion time (s; 0 = not completed)")
    for ax in axes:
        ax.set_xticks(x, labels, fontsize=7, rotation=45, ha="right")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
