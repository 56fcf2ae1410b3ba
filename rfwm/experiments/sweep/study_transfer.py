"""The transfer study: PyBullet env steps to the first completed lap when C-JEPA is
fine-tuned from the CarRacing-pretrained network (cells with ``init`` set) or from scratch.

The cells are ``train-cjepa`` runs with ``stop_at_lap``; each row is one run (seed, arm,
env steps and updates to the lap, policy episodes, data steps, seconds). Writes
``transfer.json`` (the rows and, per arm, runs, runs that lapped and their mean env steps),
``transfer.csv`` and ``transfer.png`` (steps to the lap per seed and arm).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from rfwm.experiments.spec import Spec
from rfwm.experiments.sweep.records import write_rows_csv
from rfwm.infra.errors import InputError
from rfwm.infra.io import save_json

ARMS = ("scratch", "pretrained")


@dataclass(frozen=True)
class TransferStudyOptions(Spec):
    """The transfer study takes no options: a cell's arm is whether its spec sets ``init``."""


def arm(spec) -> str:
    return "scratch" if getattr(spec, "init", None) is None else "pretrained"


def check(grid, tasks, options) -> None:
    if grid.kind != "train-cjepa":
        raise InputError(f'{grid.source}: study transfer needs kind = "train-cjepa", got {grid.kind!r}')
    for c, s in tasks:
        init = getattr(s, "init", None)
        if init is not None and not Path(init).exists():
            raise InputError(
                f"{grid.source}: cell {c.name}: init {init}: no pretrained model "
                "(train one with `rfwm train-cjepa --env carracing`)"
            )
        data = s.data if isinstance(s.data, tuple) else (s.data,) if s.data is not None else ()
        for d in data:
            if not list(Path(d).glob("episode_*.npz")):
                raise InputError(
                    f"{grid.source}: cell {c.name}: data {d}: no episode_*.npz files (write them with `rfwm collect`)"
                )


def _results(r) -> dict:
    """A run's results: its metrics, or the ``results`` of the model's sidecar JSON."""
    if "steps_to_lap" in r.metrics:
        return r.metrics
    side = Path(r.directory) / "cjepa.json"
    return json.loads(side.read_text()).get("results", {}) if side.exists() else r.metrics


def _row(r) -> dict:
    res = _results(r)
    lap = res.get("steps_to_lap")
    return {
        "seed": r.spec.seed,
        "arm": arm(r.spec),
        "env_steps_to_lap": None if lap is None else lap["env_steps"],
        "updates_to_lap": None if lap is None else lap["update"],
        "policy_episodes": len(res.get("policy_episodes") or ()),
        "data_env_steps": res.get("data_env_steps"),
        "seconds": res.get("seconds_this_run"),
        "run": str(r.directory),
    }


def post(output: Path, grid, results, options) -> dict:
    rows = sorted((_row(r) for r in results), key=lambda r: (r["seed"], ARMS.index(r["arm"])))
    summary = {}
    for a in ARMS:
        got = [r["env_steps_to_lap"] for r in rows if r["arm"] == a]
        reached = [g for g in got if g is not None]
        summary[a] = {
            "runs": len(got),
            "lapped": len(reached),
            "mean_env_steps_to_lap": (sum(reached) / len(reached)) if reached else None,
        }
    save_json(output / "transfer.json", {"command": "transfer-study", "results": {"summary": summary, "rows": rows}})
    write_rows_csv(output / "transfer.csv", rows)
    plot_transfer(rows, output / "transfer.png")
    return {"summary": summary, "rows": rows, "transfer": str(output / "transfer.json")}


def plot_transfer(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from rfwm.infra.io import save_figure

    seeds = sorted({r["seed"] for r in rows})
    fig, ax = plt.subplots(figsize=(6, 3.6))
    width = 0.38
    for i, a in enumerate(ARMS):
        ys = []
        for s in seeds:
            r = next((r for r in rows if r["seed"] == s and r["arm"] == a), None)
            ys.append(np.nan if r is None or r["env_steps_to_lap"] is None else r["env_steps_to_lap"])
        ax.bar(
            np.arange(len(seeds)) + (i - 0.5) * width,
            ys,
            width,
            label="from scratch" if a == "scratch" else "CarRacing-pretrained",
        )
    ax.set_xticks(np.arange(len(seeds)), [f"seed {s}" for s in seeds])
    ax.set_ylabel("PyBullet env steps to the first lap")
    ax.set_title("C-JEPA fine-tuning in PyBullet (E1)")
    ax.legend()
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
