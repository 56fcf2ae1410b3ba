"""``rfwm train-wjepa``, ``rfwm eval-wjepa`` and ``rfwm sweep-wjepa``."""
from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from rfwm.cli.cjepa import LazyBar, atlas_bar
from rfwm.cli.common import seed_option, spec_from_options, spec_option, user_errors
from rfwm.experiments import wjepa as runs
from rfwm.experiments.wjepa import EvalWJEPASpec, TrainWJEPASpec
from rfwm.infra.errors import InputError

_REPR_FIELDS = ("window_length", "segment_length", "hop", "dim", "delay", "pixels")


def repr_options(fn):
    """Representation-generation options (parameters tau, L, hop, dim, delay, pixels), with
    the defaults and help of :class:`TrainWJEPASpec`."""
    for field, name in reversed(list(zip(_REPR_FIELDS, ("tau", "L", "hop", "dim", "delay", "pixels")))):
        default = TrainWJEPASpec.field_default(field)
        fn = click.option("--" + field.replace("_", "-"), name, type=int, default=default,
                          show_default=default is not None, help=TrainWJEPASpec.field_help(field))(fn)
        fn.__click_params__[-1].spec_field = (TrainWJEPASpec, field)
    return fn


def make_repr_cfg(kind, tau, L, hop, dim, delay, pixels):
    """The validated representation config of :func:`repr_options`' values."""
    return runs.repr_config(kind, tau, L, hop, dim, delay, pixels)


def collect_heldout(output: Path, scenario: str, controller: str, episodes: int, max_steps: int, spacing,
                    seed: int, cjepa_path: Path, horizon: int) -> tuple[Path, Path]:
    """:func:`rfwm.experiments.wjepa.collect_heldout` with progress bars on stderr."""
    laps = LazyBar(auto_close=False, desc="held-out laps", unit="step", leave=False)
    try:
        return runs.collect_heldout(output, scenario, controller, episodes, max_steps, spacing, seed, cjepa_path,
                                    horizon, progress=laps.update, atlas_progress=atlas_bar().to)
    finally:
        laps.close()


def _train_options(fn):
    opts = [spec_option(TrainWJEPASpec, "repr"), spec_option(TrainWJEPASpec, "data", required=True),
            spec_option(TrainWJEPASpec, "latents", required=True),
            click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
                         help="Output checkpoint (.pt).")]
    opts += [spec_option(TrainWJEPASpec, name) for name in _REPR_FIELDS + (
        "epochs", "batch", "lr", "lr_decay", "weight_decay", "ema", "horizon", "condition", "val_episodes", "threads")]
    opts += [spec_option(TrainWJEPASpec, "resume", show_default=False),
             spec_option(TrainWJEPASpec, "no_cache", show_default=False), spec_option(TrainWJEPASpec, "seed"),
             user_errors]
    for o in reversed(opts):
        fn = o(fn)
    return fn


@click.command("train-wjepa")
@_train_options
def train_wjepa_cmd(output, **options):
    """Train W-JEPA on collected episodes and their C-JEPA latents.

    Representations are computed with the fast kernels and cached (keyed by the CSI and
    the parameters). Writes OUTPUT (best-validation weights, torch, weights_only),
    OUTPUT.ckpt.pt (every epoch; --resume continues from it), OUTPUT.json (config,
    validation L_P per horizon vs last-value and linear AR), OUTPUT_metrics.csv and
    OUTPUT_curves.png.

    \b
    Examples:
      rfwm collect --scenario E1 --controller pid-eps --episodes 16 --max-steps 3000 -o data/e1 --seed 100
      rfwm latents --data data/e1 -o data/e1_latents
      rfwm train-wjepa --repr csi --data data/e1 --latents data/e1_latents -o wjepa_csi.pt
      rfwm train-wjepa --repr pi --dim 5 --window-length 64 --data data/e1 --latents data/e1_latents -o wjepa_pi.pt
      rfwm train-wjepa --repr spectrogram --no-condition --data data/e1 --latents data/e1_latents -o spec_uncond.pt
    """
    spec = spec_from_options(TrainWJEPASpec, options)
    bar = LazyBar(desc="epoch", unit="batch", leave=False)

    def on_epoch(row: dict) -> None:
        bar.close()
        val = f", val L_P@H {row['val_L_P_H']:.4f} W" if "val_L_P_H" in row else ""
        click.echo(f"epoch {row['epoch']}: L_P {row['L_P']:.4f} W, L_W {row['L_W']:.4f}{val} ({row['seconds']:.1f} s)",
                   err=True)

    try:
        result = runs.train_wjepa(spec, output, on_batch=bar.to, on_epoch=on_epoch,
                                  on_status=lambda s: click.echo(s, err=True))
    finally:
        bar.close()
    if "val_L_P" in result:
        v = result["val_L_P"]
        click.echo(f"validation L_P at H={spec.horizon}: W-JEPA {v['wjepa'][-1]:.4f} W, last value "
                   f"{v['last_value'][-1]:.4f} W, linear AR {v['linear_ar'][-1]:.4f} W")
    click.echo(f"wrote {output} ({result['train_seconds']:.0f} s, {result['seconds_per_epoch']:.1f} s/epoch)")


@click.command("eval-wjepa")
@click.option("--model", "model", type=click.Path(path_type=Path), multiple=True,
              default=EvalWJEPASpec.field_default("model"), help=EvalWJEPASpec.field_help("model"))
@spec_option(EvalWJEPASpec, "data")
@spec_option(EvalWJEPASpec, "latents")
@spec_option(EvalWJEPASpec, "scenario")
@spec_option(EvalWJEPASpec, "controller")
@spec_option(EvalWJEPASpec, "episodes")
@spec_option(EvalWJEPASpec, "max_steps")
@spec_option(EvalWJEPASpec, "spacing")
@spec_option(EvalWJEPASpec, "cjepa")
@spec_option(EvalWJEPASpec, "sweeps")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output directory.")
@spec_option(EvalWJEPASpec, "seed")
@user_errors
def eval_wjepa_cmd(output, **options):
    """Power-prediction error L_P per horizon on held-out laps, against the baselines.

    Evaluates each model and, on the same steps, last value (p_hat_{t+k} = p_t), a linear
    AR predictor on the power history (fitted on the models' training laps), and the
    models trained without (h, z). With no --data, fresh laps are collected with reset
    seeds SEED.. (refused if they overlap the training seeds) and their latents computed.
    Writes OUTPUT/metrics.json (per name: L_P and L_P_std lists over k = 1..H in W;
    T_G_ms and step_ms per representation), OUTPUT/metrics.csv, prediction_error.png,
    error_boxes.png and power_trace.png.

    \b
    Examples:
      rfwm eval-wjepa --seed 7 -o eval/
      rfwm eval-wjepa --model wjepa_pi.pt --data data/test --latents data/test_latents -o eval_pi/
      rfwm eval-wjepa --seed 7 --sweeps sweep/ -o eval/     # + L_P and T_G vs L, m, tau
    """
    spec = spec_from_options(EvalWJEPASpec, options)
    laps = LazyBar(auto_close=False, desc="held-out laps", unit="step", leave=False)
    models = LazyBar(auto_close=False, desc="evaluating", unit="model")

    def model_done(n: int) -> None:
        laps.close()
        models.update(n)

    try:
        metrics = runs.evaluate_wjepa(spec, output, progress=model_done, lap_progress=laps.update,
                                      atlas_progress=atlas_bar().to)
    finally:
        laps.close()
        models.close()
    H, summary = metrics["horizon"], metrics["summary"]
    for n in runs.predictor_names(metrics):
        click.echo(f"{n:28s} L_P(k=1..{H}) = " + " ".join(f"{v:.4f}" for v in metrics[n]["L_P"]) + " W")
    if summary:
        click.echo(f"best {summary['best']}: {100 * summary['reduction_vs_last_value_H']:.0f}% lower L_P than "
                   f"last value at H={H}")
    click.echo(f"wrote {output / 'metrics.json'}")

SWEEP_PARAMS = {"L": "segment_length", "m": "dim", "tau": "window_length"}


def _plot_sweep(rows: list[dict], param: str, kind: str, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    v = [r["value"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4))
    ax.errorbar(v, [r["L_P_H"] for r in rows], yerr=[r["L_P_H_std"] for r in rows], marker="o", capsize=3,
                label="L_P at H (mean +- std over steps)")
    ax.axhline(rows[0]["last_value_L_P_H"], ls="--", c="gray", label="last value")
    ax.set_xlabel(param)
    ax.set_ylabel("L_P (W)")
    ax2 = ax.twinx()
    ax2.plot(v, [r["T_G_ms"] for r in rows], "s:", c="tab:red", label="T_G (ms / step)")
    ax2.set_ylabel("T_G, representation update (ms)", color="tab:red")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{kind}-based W-JEPA vs {param}")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


@click.command("sweep-wjepa")
@click.option("--repr", "kind", type=click.Choice(("spectrogram", "pi")), required=True)
@click.option("--param", type=click.Choice(tuple(SWEEP_PARAMS)), required=True,
              help="L: spectrogram segment length; m: PI embedding dimension; tau: window length.")
@click.option("--values", required=True, help="Comma-separated values, e.g. 8,16,32.")
@click.option("--data", "data_dir", type=click.Path(path_type=Path), required=True, help="Training episodes.")
@click.option("--latents", "latents_dir", type=click.Path(path_type=Path), required=True, help="Their latents.")
@repr_options
@click.option("--epochs", type=int, default=10, show_default=True, help="Training epochs per value.")
@click.option("--heldout-seed", type=int, default=7, show_default=True, help="Reset seed of the held-out laps.")
@click.option("--episodes", type=int, default=2, show_default=True, help="Held-out laps.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output directory.")
@seed_option
@user_errors
def sweep_wjepa_cmd(kind, param, values, data_dir, latents_dir, tau, L, hop, dim, delay, pixels, epochs, heldout_seed,
                    episodes, output, seed):
    """L_P and generation time T_G vs one representation parameter (the paper's table).

    For each value, trains a W-JEPA (same data, seed and epochs; other parameters as
    given), evaluates L_P on the same fresh held-out laps, and measures T_G (median
    per-step cost of the online representation update). Finished values are skipped on
    a re-run. Writes OUTPUT/sweep_<repr>_<param>.json/.csv/.png and the models.

    \b
    Examples:
      rfwm sweep-wjepa --repr spectrogram --param L --values 8,16,32 --data data/e1 --latents data/e1_latents -o sweep/
      rfwm sweep-wjepa --repr pi --param m --values 3,5,10 --data data/e1 --latents data/e1_latents -o sweep/
    """
    import torch

    from rfwm.infra.io import atomic_path, save_json
    from rfwm.wjepa.dataset import episode_files, load_episode_csi
    from rfwm.wjepa.evaluate import baseline_errors, generation_time_ms, model_episodes, wjepa_errors
    from rfwm.wjepa.model_io import load_wjepa
    from rfwm.wjepa.run import reset_seeds, train
    from rfwm.wjepa.trainer import TrainConfig

    from rfwm.cli.common import parse_int_list
    from rfwm.infra.model_registry import shipped_model

    if param == "L" and kind != "spectrogram" or param == "m" and kind != "pi":
        raise InputError(f"--param {param} does not apply to --repr {kind}")
    vals = parse_int_list(values, "values")
    clash = sorted(set(reset_seeds(data_dir)) & set(range(heldout_seed, heldout_seed + episodes)))
    if clash:
        raise InputError(f"--heldout-seed {heldout_seed}: reset seeds {clash} were used for training")
    output.mkdir(parents=True, exist_ok=True)
    cjepa = Path(json.loads((Path(latents_dir) / "latents.json").read_text()).get("model", shipped_model("cjepa_e1"))) \
        if (Path(latents_dir) / "latents.json").exists() else shipped_model("cjepa_e1")
    test_data, test_lat = collect_heldout(output, "E1", "pid-eps", episodes, 3000, None, heldout_seed, cjepa, 5)
    pairs = episode_files(test_data, test_lat)
    powers = [load_episode_csi(ep)[1].astype(np.float64) for ep, _ in pairs]
    csi0, _ = load_episode_csi(pairs[0][0])
    rows = []
    for v in vals:
        base = dict(tau=tau, L=L, hop=hop, dim=dim, delay=delay, pixels=pixels)
        base[{"L": "L", "m": "dim", "tau": "tau"}[param]] = v
        if param == "L":
            base["hop"] = None
        rcfg = make_repr_cfg(kind, **base)
        path = output / f"wjepa_{kind}_{param}{v}.pt"
        if not path.exists():
            click.echo(f"training {kind} with {param} = {v}", err=True)
            train(data_dir, latents_dir, path, rcfg, TrainConfig(epochs=epochs), seed=seed)
        m = load_wjepa(path)
        err = wjepa_errors(m, model_episodes(m, pairs))
        lv = baseline_errors(powers, m.horizon, np.asarray(m.meta["linear_ar"]["coef"]))["last_value"]
        torch.set_num_threads(1)
        rows.append({"value": v, "L_P": err.mean(0).tolist(), "L_P_H": float(err[:, -1].mean()),
                     "L_P_H_std": float(err[:, -1].std()), "last_value_L_P_H": float(lv[:, -1].mean()),
                     "T_G_ms": generation_time_ms(m, csi0), "model": str(path), "repr": m.repr_cfg.to_dict()})
        click.echo(f"{param} = {v}: L_P at H {rows[-1]['L_P_H']:.4f} +- {rows[-1]['L_P_H_std']:.4f} W, "
                   f"T_G {rows[-1]['T_G_ms']:.3f} ms")
    stem = output / f"sweep_{kind}_{param}"
    save_json(stem.with_suffix(".json"), {"repr": kind, "param": param, "epochs": epochs, "seed": seed,
                                          "heldout_seed": heldout_seed, "rows": rows})
    with atomic_path(stem.with_suffix(".csv")) as tmp:
        tmp.write_text(f"{param},L_P_H_W,L_P_H_std_W,T_G_ms\n" + "\n".join(
            f"{r['value']},{r['L_P_H']:.6g},{r['L_P_H_std']:.6g},{r['T_G_ms']:.6g}" for r in rows) + "\n")
    _plot_sweep(rows, param, kind, stem.with_suffix(".png"))
