"""The closed-loop figures: a run's path and power (``trajectory.png``, ``power.png``), its
resilience pipeline (``resilience.png``) and the report's energy / completion-time bars
(``energy_time.png``). Times in s, powers in W, energies in J (plotted in mJ).

Example::

    plot_run(env.scene, out["trace"], run / "trajectory.png", run / "power.png", "E1 pid, seed 0")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(scene, trace: dict, path_map: Path, path_power: Path, title: str) -> None:
    """``path_map``: the scene with the path, coloured by rho_t (transmitted / skipped and
    imagined); ``path_power``: the needed power p_t, W-JEPA's one-step forecast and the
    uplinks, and the cumulative uplink energy. ``trace``: the run's (T,) columns."""
    plt = _pyplot()
    from rfwm.infra.io import save_figure
    from rfwm.sim_bridge.scene.plots import draw_scene

    fig, ax = plt.subplots(figsize=(8, 6.5))
    draw_scene(ax, scene)
    rho = trace["rho"].astype(bool)
    ax.scatter(trace["x"][rho], trace["y"][rho], s=2, c="tab:blue", zorder=6, label="transmitted")
    ax.scatter(
        trace["x"][~rho],
        trace["y"][~rho],
        s=5,
        c="tab:orange",
        zorder=7,  # on top: where it imagined
        label=f"skipped, imagined ({int((~rho).sum())} of {rho.size} steps)",
    )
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


def plot_resilience(
    trace: dict,
    threshold: float,
    events: list[dict],
    onset: int | None,
    path: Path,
    title: str,
    lens_threshold: float = float("inf"),
) -> None:
    """Delta_t, the detector's statistic against delta, the lens check, detections /
    adaptations and reward."""
    plt = _pyplot()
    from rfwm.infra.constants import CONTROL_STEP_S
    from rfwm.infra.io import save_figure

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
    axes[2].fill_between(
        t,
        0,
        1,
        where=trace["adapting"] > 0,
        color="tab:orange",
        alpha=0.3,
        transform=axes[2].get_xaxis_transform(),
        label="braking while adapting",
    )
    axes[2].set_ylabel("cumulative reward")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        if onset is not None:
            ax.axvline(onset * CONTROL_STEP_S, c="k", ls=":", lw=0.8)
        for e in events:
            ax.axvline(
                e["step"] * CONTROL_STEP_S, c="tab:green" if e["action"] != "none" else "tab:gray", lw=0.8, alpha=0.8
            )
    axes[1].legend(fontsize=8, loc="upper left")
    axes[2].legend(fontsize=8, loc="upper left")
    fig.suptitle(f"{title} (dotted: onset; green: adaptation; gray: detection only)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def plot_report(rows: list[dict], path: Path) -> None:
    """Uplink energy and completion time (mean +- std) per report row, side by side."""
    plt = _pyplot()
    from rfwm.infra.io import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    labels = [
        f"{r['scenario']}{'' if not r['carrier'] else ' ' + str(r['carrier'])}\n{r['controller']}"
        f"{'' if not r['repr'] else ' ' + r['repr']}{'' if not r['losses'] else ' k=' + str(r['losses'])}"
        for r in rows
    ]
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
