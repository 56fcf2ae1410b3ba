"""The resilience study (E7/E8): one row per closed-loop cell, the E7 reward curves and the
E8 recovery grid over the VAE adaptation's data ratio r and epochs E.

Writes ``resilience.json`` (onset, controller, rows) and ``resilience.csv`` (per run: lap
completion, reward, detections, adaptation time measured and modelled, interruption),
``e7_reward.png`` (cumulative reward, with and without adaptation) and ``e8_grid.png``
(lap completion and modelled adaptation time over r x E, reward over time).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.experiments.spec import Spec
from rfwm.experiments.sweep.records import write_rows_csv
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError
from rfwm.infra.io import save_json


@dataclass(frozen=True)
class ResilienceStudyOptions(Spec):
    """The resilience study takes no options: its rows follow from the cells' specs."""


def check(grid, tasks, options) -> None:
    if grid.kind != "closed-loop":
        raise InputError(f'{grid.source}: study resilience needs kind = "closed-loop", got {grid.kind!r}')
    bad = sorted({s.scenario for _, s in tasks if s.scenario.strip().upper() not in ("E7", "E8")})
    if bad:
        raise InputError(f"{grid.source}: study resilience runs E7 and E8 cells, got scenario {', '.join(bad)}")


def _adaptation(r) -> tuple:
    """The VAE adaptation's (r, E) of a cell: its spec's, else the resolved ones its run recorded."""
    ratio, epochs = r.spec.ratio, r.spec.epochs
    if ratio is None or epochs is None:
        try:
            res = json.loads((Path(r.directory) / "config.json").read_text()).get("resilience") or {}
        except (OSError, ValueError):
            res = {}
        ratio = res.get("ratio") if ratio is None else ratio
        epochs = res.get("epochs") if epochs is None else epochs
    return ratio, epochs


def _row(r) -> dict:
    s, m = r.spec, r.metrics
    res = m.get("resilience") or {}
    first = res.get("first_adaptation") or {}
    sc = s.scenario.strip().upper()
    adapt = bool(s.adapt)
    detect = res.get("first_detection_step")
    ratio, epochs = _adaptation(r) if sc == "E8" and adapt else (None, None)
    return {
        "scenario": sc,
        "adapt": adapt,
        "ratio": ratio,
        "epochs": epochs,
        "seed": s.seed,
        "run": str(r.directory),
        "lap_completion": m["lap_completion"],
        "completion_time_s": m["completion_time_s"],
        "total_reward": m["total_reward"],
        "termination": m["termination"],
        "detections": res.get("detections"),
        "adaptations": res.get("adaptations"),
        "first_detection_step": detect,
        "detection_delay_steps": None if detect is None else detect - s.onset,
        "adaptation_wall_s": res.get("adaptation_wall_s"),
        "adaptation_modelled_s": first.get("adaptation_modelled_s"),
        "interruption_steps": res.get("interruption_steps"),
        "hsv": first.get("theta") if sc == "E7" else None,
    }


def post(output: Path, grid, results, options) -> dict:
    rows = sorted((_row(r) for r in results), key=lambda r: r["seed"])  # per seed: E7, then E8
    onset = results[0].spec.onset
    controller = results[0].spec.controller
    save_json(output / "resilience.json", {"onset": onset, "controller": controller, "rows": rows})
    write_rows_csv(output / "resilience.csv", rows)
    e7 = [r for r in rows if r["scenario"] == "E7"]
    e8 = [r for r in rows if r["scenario"] == "E8"]
    if e7:
        plot_e7(e7, onset, output / "e7_reward.png")
    if e8:
        ratios = sorted({r["ratio"] for r in e8 if r["adapt"]})
        epochs = sorted({r["epochs"] for r in e8 if r["adapt"]})
        plot_e8(e8, ratios, epochs, onset, output / "e8_grid.png")
    return {"runs": len(rows), "rows": rows, "resilience": str(output / "resilience.json")}


def cumulative_reward(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Time (s) and cumulative reward of a closed-loop run from its ``trace.csv``."""
    lines = Path(run_dir, "trace.csv").read_text().splitlines()
    cols = lines[0].split(",")
    it, ir = cols.index("time_s"), cols.index("reward")
    table = [line.split(",") for line in lines[1:]]
    t = np.array([float(r[it]) for r in table], dtype=np.float64)
    return t, np.cumsum(np.array([float(r[ir]) for r in table], dtype=np.float64))


def plot_e7(rows: list[dict], onset: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure

    fig, ax = plt.subplots(figsize=(8, 4))
    for adapt, colour in ((False, "tab:red"), (True, "tab:blue")):
        for i, r in enumerate(sorted((r for r in rows if r["adapt"] == adapt), key=lambda r: r["seed"])):
            t, cum = cumulative_reward(Path(r["run"]))
            ax.plot(
                t,
                cum,
                c=colour,
                lw=1.2,
                alpha=0.8,
                label=("with adaptation" if adapt else "without adaptation") if i == 0 else None,
            )
    ax.axvline(onset * CONTROL_STEP_S, c="k", ls="--", lw=0.8, label="illumination change")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cumulative reward")
    ax.set_title("E7: reward under an illumination change")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _e8_tables(rows, ratios, epochs):
    """Mean lap completion, mean modelled adaptation time and 'k/n laps' per (r, E)."""
    grid = [r for r in rows if r["adapt"]]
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
    return lap, adapt_s, laps_done


def plot_e8(rows: list[dict], ratios, epochs, onset: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure

    lap, adapt_s, laps_done = _e8_tables(rows, ratios, epochs)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, data, title, cmap in (
        (axes[0], 100 * lap, "lap completion (%, mean over seeds)", "RdYlGn"),
        (axes[1], adapt_s, "adaptation time per adaptation, modelled (s)", "viridis"),
    ):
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
    first_seed = min(r["seed"] for r in rows)
    for g in rows:
        t, cum = cumulative_reward(Path(g["run"]))
        label = "no adaptation" if not g["adapt"] else f"r={g['ratio']:g}, E={g['epochs']}"
        ax.plot(
            t,
            cum,
            lw=1,
            label=label if g["seed"] == first_seed else None,
            c="k" if not g["adapt"] else None,
            ls="--" if not g["adapt"] else "-",
        )
    ax.axvline(onset * CONTROL_STEP_S, c="k", ls=":", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cumulative reward")
    ax.set_title("E8: reward over time", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
