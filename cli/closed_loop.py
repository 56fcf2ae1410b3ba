"""``rfwm closed-loop`` and ``rfwm report``."""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import click
import numpy as np

from rfwm.errors import InputError

from .common import seed_option, user_errors, write_sidecar

MODELS = Path(__file__).resolve().parent.parent / "models"
METRIC_KEYS = ("completion_time_s", "total_reward", "uplink_rounds", "uplink_energy_J", "uplink_latency_ms",
               "downlink_latency_ms", "lap_completion")


def _plot_run(scene, trace: dict, path_map: Path, path_power: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.io import save_figure
    from sim_bridge.plots import draw_scene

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


@click.command("closed-loop")
@click.option("--scenario", default="E1", show_default=True,
              help="E1 nominal, E2 scatterers, E3 AP handover, E4 carrier (--carrier 1.9e9|2.6e9), "
                   "E5 representations (--repr), E6 forced consecutive uplink losses (--losses).")
@click.option("--carrier", type=float, default=None, help="Carrier in Hz (E4: 1.9e9 or 2.6e9).")
@click.option("--controller", type=click.Choice(("proposed", "always", "dqn", "pid")), default="proposed",
              show_default=True, help="proposed: C-JEPA + W-JEPA + predictive scheduler; always: C-JEPA sending "
                                      "every step; dqn / pid: image every step.")
@click.option("--repr", "kind", type=click.Choice(("csi", "spectrogram", "pi")), default="csi", show_default=True,
              help="W-JEPA representation (proposed controller).")
@click.option("--laps", type=int, default=1, show_default=True)
@click.option("--max-steps", type=int, default=4000, show_default=True, help="Step limit (35 ms each).")
@click.option("--min-skips", type=int, default=None, help="Scheduler: skips after each uplink [default: SchedulerConfig].")
@click.option("--max-skips", type=int, default=None, help="Scheduler: most consecutive skips [default: SchedulerConfig].")
@click.option("--losses", type=int, default=0, show_default=True, help="E6: consecutive uplink attempts lost.")
@click.option("--loss-start", type=int, default=380, show_default=True,
              help="E6: step at which the losses start (380: just before the first bend of the E1 lap).")
@click.option("--cjepa", "cjepa_path", type=click.Path(path_type=Path), default=None, help="[default: shipped]")
@click.option("--wjepa", "wjepa_path", type=click.Path(path_type=Path), default=None,
              help="[default: models/wjepa_<repr>.pt]")
@click.option("--dqn", "dqn_path", type=click.Path(path_type=Path), default=None, help="[default: models/dqn_e1.pt]")
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Run directory.")
@seed_option
@user_errors
def closed_loop_cmd(scenario, carrier, controller, kind, laps, max_steps, min_skips, max_skips, losses, loss_start,
                    cjepa_path, wjepa_path, dqn_path, spacing, output, seed):
    """Run the synchronized closed loop: robot, ray-traced channel, remote controller, link.

    Writes OUTPUT/metrics.json (completion_time_s, total_reward, uplink_rounds,
    uplink_energy_J, uplink_latency_ms, downlink_latency_ms, lap_completion, ...),
    OUTPUT/trace.csv (per step: pose, rho, p, p_hat, reward, action, energy, latencies),
    OUTPUT/trajectory.png (path coloured by rho), OUTPUT/power.png and OUTPUT/config.json.

    \b
    Examples:
      rfwm closed-loop --scenario E1 --controller proposed -o runs/e1/proposed_s0
      rfwm closed-loop --scenario E3 --controller dqn --seed 1 -o runs/e3/dqn_s1
      rfwm closed-loop --scenario E4 --carrier 2.6e9 --controller pid -o runs/e4_26/pid_s0
      rfwm closed-loop --scenario E6 --losses 10 -o runs/e6/proposed_k10
    """
    import torch
    from tqdm import tqdm

    from rfwm.io import atomic_path, save_json
    from rfwm.link import LinkConfig
    from rfwm.scheduling import PredictiveScheduler, SchedulerConfig
    from sim_bridge.channel import CONTROL_STEP_S
    from sim_bridge.closed_loop import (HoldingController, LatentController, LossSchedule, env_scenario,
                                        power_prediction_error, run_closed_loop)

    from .world import _make_env

    torch.set_num_threads(1)
    if laps < 1 or max_steps < 1:
        raise InputError(f"--laps and --max-steps must be >= 1, got {laps}, {max_steps}")
    if losses < 0 or loss_start < 0:
        raise InputError(f"--losses and --loss-start must be >= 0, got {losses}, {loss_start}")
    sc_key = scenario.strip().upper()
    base = env_scenario(sc_key)
    if sc_key == "E6" and losses == 0:
        losses = 5
    sched_cfg = SchedulerConfig(**{k: v for k, v in (("min_skips", min_skips), ("max_skips", max_skips))
                                   if v is not None}).validate()
    env = _make_env(base, carrier, "pid" if controller == "pid" else "pid-discrete", max_steps, spacing, laps=laps)
    models = {}
    if controller in ("proposed", "always"):
        from rfwm.cjepa.trainer import model_from_checkpoint
        cjepa_path = Path(cjepa_path or MODELS / "cjepa_e1.pt")
        cj = model_from_checkpoint(cjepa_path)[0]
        models["cjepa"] = str(cjepa_path)
        if controller == "proposed":
            from rfwm.wjepa.model_io import load_wjepa
            wjepa_path = Path(wjepa_path or MODELS / f"wjepa_{kind}.pt")
            wj = load_wjepa(wjepa_path)
            models["wjepa"] = str(wjepa_path)
            ctrl = LatentController(cj, wj, PredictiveScheduler(sched_cfg))
        else:
            ctrl = LatentController(cj)
    elif controller == "dqn":
        from rfwm.dqn import load_dqn
        dqn_path = Path(dqn_path or MODELS / "dqn_e1.pt")
        ctrl = HoldingController("dqn", env, load_dqn(dqn_path))
        models["dqn"] = str(dqn_path)
    else:
        ctrl = HoldingController("pid", env)
    output.mkdir(parents=True, exist_ok=True)
    config = {"scenario": sc_key, "env_scenario": base, "carrier": carrier, "controller": controller,
              "repr": kind if controller == "proposed" else None, "laps": laps, "max_steps": max_steps,
              "scheduler": sched_cfg.to_dict() if controller == "proposed" else None,
              "losses": LossSchedule(loss_start, losses).to_dict(), "models": models, "seed": seed,
              "spacing": spacing, "link": dataclasses.asdict(LinkConfig())}
    save_json(output / "config.json", config)
    t0 = time.perf_counter()
    with tqdm(total=max_steps, desc=f"closed loop {sc_key} {controller}", unit="step", file=sys.stderr) as bar:
        out = run_closed_loop(env, ctrl, seed, max_steps, LossSchedule(loss_start, losses),
                              on_step=lambda t: bar.update(1))
    wall = time.perf_counter() - t0
    m = out["metrics"]
    m["wall_s"] = wall
    m["realtime_factor"] = m["steps"] * CONTROL_STEP_S / wall
    m["power_prediction_L1_W"] = power_prediction_error(out["trace"])
    m["scenario"], m["controller"], m["repr"], m["seed"] = sc_key, controller, config["repr"], seed
    m["losses"] = losses
    m["loss_start"] = loss_start if losses else None
    m["max_skips"] = sched_cfg.max_skips if controller == "proposed" else None
    m["min_skips"] = sched_cfg.min_skips if controller == "proposed" else None
    save_json(output / "metrics.json", m)
    tr = out["trace"]
    keys = list(tr.keys())
    with atomic_path(output / "trace.csv") as tmp:
        lines = [",".join(keys + ["reason"])]
        for i in range(len(tr["reward"])):
            lines.append(",".join(f"{tr[k][i]:.6g}" for k in keys) + f",{out['reasons'][i]}")
        tmp.write_text("\n".join(lines) + "\n")
    title = f"{sc_key} {controller}" + (f" ({kind})" if controller == "proposed" else "") + f", seed {seed}"
    _plot_run(env.scene, tr, output / "trajectory.png", output / "power.png", title)
    env.close()
    done = f"lap in {m['completion_time_s']:.1f} s" if m["completion_time_s"] else \
        f"{100 * m['lap_completion']:.0f}% of the lap ({m['termination']})"
    click.echo(f"{title}: {done}; reward {m['total_reward']:.1f}; {m['uplink_rounds']} uplinks, "
               f"{1e3 * m['uplink_energy_J']:.3f} mJ; {m['realtime_factor']:.1f}x real time")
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
    from rfwm.io import atomic_path, save_json

    from rfwm.scheduling import SchedulerConfig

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
                      ("E5", "E5 representations in the loop")):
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

    from rfwm.io import save_figure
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
