"""The W-JEPA parameter study: L_P and the generation time T_G against one representation
parameter (the paper's table), every model on the same fresh held-out laps.

The cells are ``train-wjepa`` runs; the swept parameter is ``parameter`` (a spec field) or the
grid's one axis other than ``seed`` and ``repr``. Held-out laps (reset seeds
``heldout_seed..+episodes-1``, refused if they overlap the training data's) and their C-JEPA
latents go to ``heldout/`` (:func:`rfwm.experiments.wjepa.collect_heldout`). Per representation it writes ``sweep_<repr>_<param>.json``
(rows: value, L_P per horizon, L_P at H with its std over steps, the last-value baseline at
H, T_G in ms; pooled over the seeds of a value), ``.csv`` and ``.png``; ``<param>`` is
``L``, ``m`` or ``tau`` for segment_length, dim and window_length, as ``rfwm eval-wjepa
--sweeps`` reads them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.experiments.spec import Spec, param
from rfwm.experiments.wjepa import EvalWJEPASpec
from rfwm.infra.errors import InputError
from rfwm.infra.io import atomic_path, save_json

#: spec field -> the parameter's symbol in file names and plots
SYMBOLS = {"segment_length": "L", "dim": "m", "window_length": "tau"}


@dataclass(frozen=True)
class WJEPAStudyOptions(Spec):
    """Options of the W-JEPA study (the grid's ``[study_options]``); the held-out laps'
    defaults are those of ``rfwm eval-wjepa``."""

    parameter: str | None = param(
        None, "The swept train-wjepa field; none: the grid's one axis other than seed and repr."
    )
    heldout_seed: int = param(7, "Reset seed of the first held-out lap.", minimum=0)
    episodes: int = param(EvalWJEPASpec.field_default("episodes"), "Held-out laps.", minimum=1)
    scenario: str = param(EvalWJEPASpec.field_default("scenario"), "Scenario of the held-out laps.")
    controller: str = param(EvalWJEPASpec.field_default("controller"), "Controller driving the held-out laps.")
    max_steps: int = param(EvalWJEPASpec.field_default("max_steps"), "Step limit of a held-out lap.", minimum=1)
    spacing: float | None = param(None, "Channel atlas grid spacing in m; none: the atlas's default grid.")
    cjepa: Path | None = param(
        None,
        "C-JEPA for the held-out latents; none: the one the training latents were "
        "computed with, else the shipped cjepa_e1.",
    )


def swept_param(grid, options) -> str:
    if options.parameter is not None:
        return options.parameter
    axes = [a for a in grid.axis_names() if a not in ("seed", "repr")]
    if len(axes) != 1:
        raise InputError(
            f"{grid.source}: study wjepa needs study_options.parametereter when the grid has "
            f"{len(axes)} axes besides seed and repr ({', '.join(axes) or 'none'})"
        )
    return axes[0]


def check(grid, tasks, options) -> None:
    from rfwm.wjepa.run import reset_seeds

    if grid.kind != "train-wjepa":
        raise InputError(f'{grid.source}: study wjepa needs kind = "train-wjepa", got {grid.kind!r}')
    p = swept_param(grid, options)
    if p not in tasks[0][1].field_names():
        raise InputError(f"{grid.source}: study_options.parametereter {p!r} is not a train-wjepa field")
    held = set(range(options.heldout_seed, options.heldout_seed + options.episodes))
    for data in sorted({str(s.data) for _, s in tasks}):
        clash = sorted(set(reset_seeds(Path(data))) & held)
        if clash:
            raise InputError(
                f"{grid.source}: study_options.heldout_seed {options.heldout_seed}: reset seeds "
                f"{clash} were used for training ({data})"
            )


def _heldout_cjepa(options, latents: Path) -> Path:
    if options.cjepa is not None:
        return Path(options.cjepa)
    info = Path(latents) / "latents.json"
    if info.exists():
        model = json.loads(info.read_text()).get("model")
        if model:
            return Path(model)
    from rfwm.infra.model_registry import shipped_model

    return shipped_model("cjepa_e1")


def _row(value, models: list[Path], pairs, powers, csi0) -> dict:
    """One value of the parameter: its models' errors pooled over the held-out steps."""
    import torch

    from rfwm.wjepa.evaluate import baseline_errors, generation_time_ms, model_episodes, wjepa_errors
    from rfwm.wjepa.model_io import load_wjepa

    errs, lvs, tgs, m = [], [], [], None
    for path in models:
        m = load_wjepa(path)
        errs.append(wjepa_errors(m, model_episodes(m, pairs)))
        lvs.append(baseline_errors(powers, m.horizon, np.asarray(m.meta["linear_ar"]["coef"]))["last_value"])
        torch.set_num_threads(1)
        tgs.append(generation_time_ms(m, csi0))
    err, lv = np.concatenate(errs), np.concatenate(lvs)
    return {
        "value": value,
        "L_P": err.mean(0).tolist(),
        "L_P_H": float(err[:, -1].mean()),
        "L_P_H_std": float(err[:, -1].std()),
        "last_value_L_P_H": float(lv[:, -1].mean()),
        "T_G_ms": float(np.mean(tgs)),
        "model": str(models[0]) if len(models) == 1 else [str(p) for p in models],
        "repr": m.repr_cfg.to_dict(),
    }


def post(output: Path, grid, results, options) -> dict:
    from rfwm.experiments.wjepa import collect_heldout
    from rfwm.wjepa.dataset import episode_files, load_episode_csi
    from rfwm.wjepa.model_io import load_wjepa

    field = swept_param(grid, options)
    first = results[0]
    horizon = load_wjepa(first.directory / "wjepa.pt").horizon
    o = options
    data, lat = collect_heldout(
        output,
        o.scenario,
        o.controller,
        o.episodes,
        o.max_steps,
        o.spacing,
        o.heldout_seed,
        _heldout_cjepa(o, first.spec.latents),
        horizon,
    )
    pairs = episode_files(data, lat)
    powers = [load_episode_csi(ep)[1].astype(np.float64) for ep, _ in pairs]
    csi0, _ = load_episode_csi(pairs[0][0])
    symbol = SYMBOLS.get(field, field)
    files = {}
    for kind in sorted({r.spec.repr for r in results}):
        groups: dict = {}
        for r in results:
            if r.spec.repr == kind:
                groups.setdefault(getattr(r.spec, field), []).append(r.directory / "wjepa.pt")
        rows = [_row(v, groups[v], pairs, powers, csi0) for v in sorted(groups)]
        stem = output / f"sweep_{kind}_{symbol}"
        save_json(
            stem.with_suffix(".json"),
            {
                "repr": kind,
                "param": symbol,
                "field": field,
                "epochs": first.spec.epochs,
                "seeds": sorted({r.spec.seed for r in results}),
                "heldout_seed": options.heldout_seed,
                "rows": rows,
            },
        )
        with atomic_path(stem.with_suffix(".csv")) as tmp:
            tmp.write_text(
                f"{symbol},L_P_H_W,L_P_H_std_W,T_G_ms\n"
                + "\n".join(f"{r['value']},{r['L_P_H']:.6g},{r['L_P_H_std']:.6g},{r['T_G_ms']:.6g}" for r in rows)
                + "\n"
            )
        plot_sweep(rows, symbol, kind, stem.with_suffix(".png"))
        files[kind] = {"json": str(stem.with_suffix(".json")), "rows": rows}
    return {"param": symbol, "field": field, "files": files}


def plot_sweep(rows: list[dict], symbol: str, kind: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure

    v = [r["value"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4))
    ax.errorbar(
        v,
        [r["L_P_H"] for r in rows],
        yerr=[r["L_P_H_std"] for r in rows],
        marker="o",
        capsize=3,
        label="L_P at H (mean +- std over steps)",
    )
    ax.axhline(rows[0]["last_value_L_P_H"], ls="--", c="gray", label="last value")
    ax.set_xlabel(symbol)
    ax.set_ylabel("L_P (W)")
    ax2 = ax.twinx()
    ax2.plot(v, [r["T_G_ms"] for r in rows], "s:", c="tab:red", label="T_G (ms / step)")
    ax2.set_ylabel("T_G, representation update (ms)", color="tab:red")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{kind}-based W-JEPA vs {symbol}")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
