"""``rfwm train-wjepa`` and ``rfwm eval-wjepa``."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import click
import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError

from rfwm.cli.common import check_output_path, seed_option, user_errors, write_history_csv, write_sidecar

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
REPR_NAMES = ("csi", "spectrogram", "pi")


def shipped_model(kind: str, conditioned: bool = True) -> Path:
    """models/wjepa_<repr>.pt, or models/wjepa_<repr>_unconditioned.pt for the ablation."""
    return MODELS_DIR / f"wjepa_{kind}{'' if conditioned else '_unconditioned'}.pt"


def repr_options(fn):
    """Representation-generation options shared by training and the parameter sweep."""
    opts = [
        click.option("--window-length", "tau", type=int, default=64, show_default=True,
                     help="Window tau of CSI history (35 ms steps) for spectrogram / PI."),
        click.option("--segment-length", "L", type=int, default=16, show_default=True, help="Spectrogram segment length L."),
        click.option("--hop", type=int, default=None, help="Spectrogram hop [default: L/2]."),
        click.option("--dim", type=int, default=5, show_default=True, help="PI delay-embedding dimension m."),
        click.option("--delay", type=int, default=1, show_default=True, help="PI delay-embedding lag."),
        click.option("--pixels", type=int, default=12, show_default=True, help="PI image side (pixels x pixels)."),
    ]
    for o in reversed(opts):
        fn = o(fn)
    return fn


def make_repr_cfg(kind, tau, L, hop, dim, delay, pixels):
    from rfwm.wjepa.features import ReprConfig
    return ReprConfig(kind=kind, window_length=tau, segment_length=L, hop=hop if hop is not None else max(L // 2, 1),
                      dim=dim, delay=delay, pixels=pixels, pixel_size=1.0 / pixels).validate()


def _plot_training(history: list[dict], path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    ep = [h["epoch"] for h in history]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    axes[0].plot(ep, [h["L_P"] for h in history], label="train L_P (k=0..H)")
    if "val_L_P_mean" in history[0]:
        axes[0].plot(ep, [h["val_L_P_mean"] for h in history], label="validation L_P (k=1..H)")
        axes[0].plot(ep, [h["val_L_P_H"] for h in history], label="validation L_P at H")
    axes[0].set_xlabel("epoch")
    axes[0].set_ylabel("L_P (W)")
    axes[0].legend()
    axes[1].plot(ep, [h["L_W"] for h in history], label="L_W (latent)")
    axes[1].plot(ep, [h["var"] for h in history], label="variance hinge")
    axes[1].set_yscale("log")
    axes[1].set_xlabel("epoch")
    axes[1].legend()
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


@click.command("train-wjepa")
@click.option("--repr", "kind", type=click.Choice(REPR_NAMES), default="csi", show_default=True,
              help="Wireless observation q_t: raw CSI, spectrogram image or persistence image.")
@click.option("--data", "data_dir", type=click.Path(path_type=Path), required=True,
              help="Episode directory from rfwm collect.")
@click.option("--latents", "latents_dir", type=click.Path(path_type=Path), required=True,
              help="C-JEPA latents of those episodes from rfwm latents.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output checkpoint (.pt).")
@repr_options
@click.option("--epochs", type=int, default=20, show_default=True)
@click.option("--batch", type=int, default=100, show_default=True)
@click.option("--lr", type=float, default=1e-3, show_default=True,
              help="AdamW learning rate (the paper's 5e-3 oscillated here, see README).")
@click.option("--lr-decay", type=float, default=0.97, show_default=True, help="Learning-rate decay per epoch.")
@click.option("--weight-decay", type=float, default=3e-3, show_default=True)
@click.option("--ema", type=float, default=0.99, show_default=True, help="EMA decay of the target encoder.")
@click.option("--horizon", type=int, default=5, show_default=True, help="Prediction horizon H (steps).")
@click.option("--condition/--no-condition", default=True, show_default=True,
              help="Condition the predictor on the C-JEPA latents (h, z); --no-condition is the ablation.")
@click.option("--val-episodes", type=int, default=2, show_default=True,
              help="Last N episodes held out for model selection and the AR order.")
@click.option("--threads", type=int, default=1, show_default=True, help="Torch threads.")
@click.option("--resume", is_flag=True, help="Continue from OUTPUT's .ckpt.pt (same settings).")
@click.option("--no-cache", is_flag=True, help="Recompute representations instead of using the cache.")
@seed_option
@user_errors
def train_wjepa_cmd(kind, data_dir, output, latents_dir, tau, L, hop, dim, delay, pixels, epochs, batch, lr, lr_decay,
                    weight_decay, ema, horizon, condition, val_episodes, threads, resume, no_cache, seed):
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
    from tqdm import tqdm

    from rfwm.wjepa.run import train
    from rfwm.wjepa.trainer import TrainConfig

    check_output_path(output, (".pt",))
    if epochs < 1 or batch < 1 or horizon < 1 or threads < 1:
        raise InputError(f"--epochs, --batch, --horizon and --threads must be >= 1, got {epochs}, {batch}, {horizon}, {threads}")
    if not (lr > 0 and 0 < lr_decay <= 1 and weight_decay >= 0 and 0 <= ema < 1):
        raise InputError(f"need --lr > 0, 0 < --lr-decay <= 1, --weight-decay >= 0, 0 <= --ema < 1; "
                         f"got {lr}, {lr_decay}, {weight_decay}, {ema}")
    repr_cfg = make_repr_cfg(kind, tau, L, hop, dim, delay, pixels)
    tcfg = TrainConfig(epochs=epochs, batch=batch, lr=lr, lr_decay=lr_decay, weight_decay=weight_decay, ema=ema,
                       threads=threads)
    output.parent.mkdir(parents=True, exist_ok=True)
    bar = None

    def on_batch(done, total):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc="epoch", unit="batch", leave=False, file=sys.stderr)
        bar.update(done - bar.n)

    def on_epoch(row):
        nonlocal bar
        if bar is not None:
            bar.close()
            bar = None
        val = f", val L_P@H {row['val_L_P_H']:.4f} W" if "val_L_P_H" in row else ""
        click.echo(f"epoch {row['epoch']}: L_P {row['L_P']:.4f} W, L_W {row['L_W']:.4f}{val} ({row['seconds']:.1f} s)",
                   err=True)

    meta = train(data_dir, latents_dir, output, repr_cfg, tcfg, conditioned=condition, horizon=horizon,
                 val_episodes=val_episodes, seed=seed, resume=resume, use_cache=not no_cache, on_epoch=on_epoch,
                 on_batch=on_batch, progress=lambda s: click.echo(s, err=True))
    stem = output.with_suffix("")
    from rfwm.wjepa.model_io import load_wjepa
    loaded = load_wjepa(output)
    params = {"repr": loaded.repr_cfg.to_dict(), "train": tcfg.to_dict(), "conditioned": condition, "horizon": horizon,
              "data": str(data_dir), "latents": str(latents_dir), "val_episodes": val_episodes, "seed": seed}
    results = {k: meta[k] for k in ("val_L_P", "linear_ar", "best_epoch", "train_seconds", "seconds_per_epoch",
                                    "cjepa", "cjepa_sha256") if k in meta}
    write_sidecar(output, "train-wjepa", params, results)
    write_history_csv(meta["history"], Path(f"{stem}_metrics.csv"))
    _plot_training(meta["history"], Path(f"{stem}_curves.png"),
                   f"W-JEPA ({kind}{'' if condition else ', unconditioned'})")
    if "val_L_P" in meta:
        v = meta["val_L_P"]
        click.echo(f"validation L_P at H={horizon}: W-JEPA {v['wjepa'][-1]:.4f} W, last value {v['last_value'][-1]:.4f} W, "
                   f"linear AR {v['linear_ar'][-1]:.4f} W")
    click.echo(f"wrote {output} ({meta['train_seconds']:.0f} s, {meta['seconds_per_epoch']:.1f} s/epoch)")


def collect_heldout(output: Path, scenario: str, controller: str, episodes: int, max_steps: int, spacing,
                    seed: int, cjepa_path: Path, horizon: int) -> tuple[Path, Path]:
    """Fresh laps (reset seeds SEED..SEED+N-1) and their C-JEPA latents under OUTPUT/heldout/.
    Already-collected files are reused (the directory is keyed by its settings)."""
    from tqdm import tqdm

    from rfwm.cjepa.agent import episode_latent_arrays
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.infra.io import file_sha256, save_json, save_npz
    from rfwm.sim_bridge.robot.rollout import Policy, run_episode

    from rfwm.cli.world import _make_env

    root = output / "heldout"
    data, lat = root / "episodes", root / "latents"
    settings = {"scenario": scenario, "controller": controller, "episodes": episodes, "max_steps": max_steps,
                "spacing": spacing, "seed": seed, "cjepa_sha256": file_sha256(cjepa_path), "horizon": horizon}
    cfg_path = root / "heldout.json"
    if cfg_path.exists() and json.loads(cfg_path.read_text()) != settings:
        raise InputError(f"{root}: holds held-out laps collected with other settings ({cfg_path}); use a new -o")
    data.mkdir(parents=True, exist_ok=True)
    lat.mkdir(parents=True, exist_ok=True)
    save_json(cfg_path, settings)
    env = None
    model = None
    for i in range(episodes):
        ep, lp = data / f"episode_{i:04d}.npz", lat / f"episode_{i:04d}.npz"
        if not ep.exists():
            env = env or _make_env(scenario, None, controller, max_steps, spacing)
            policy = Policy(controller, env, np.random.default_rng([seed, i]))
            with tqdm(total=max_steps, desc=f"held-out lap {i}", unit="step", leave=False, file=sys.stderr) as bar:
                rec = run_episode(env, policy, seed + i, max_steps, on_step=lambda t: bar.update(1))
            save_npz(ep, **rec)
        if not lp.exists():
            model = model or model_from_checkpoint(cjepa_path)[0]
            with np.load(ep, allow_pickle=False) as z:
                obs, actions = z["obs"], z["action"]
            save_npz(lp, **episode_latent_arrays(model, obs, actions, horizon))
    if env is not None:
        env.close()
    return data, lat


def _plot_horizons(metrics: dict, names: list[str], horizon: int, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    ks = np.arange(1, horizon + 1)
    fig, ax = plt.subplots(figsize=(6.4, 4))
    for n in names:
        style = "--" if n in ("last_value", "linear_ar") else (":" if n.endswith("_unconditioned") else "-")
        ax.plot(ks, metrics[n]["L_P"], style, marker="o", label=n)
    ax.set_xlabel("prediction horizon k (35 ms steps)")
    ax.set_ylabel("L_P = mean |p_hat - p| (W)")
    ax.set_xticks(ks)
    ax.set_title("Uplink-power prediction error on held-out laps")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _plot_error_boxes(errors: dict[str, np.ndarray], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    names = list(errors)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.boxplot([errors[n][:, -1] for n in names], showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("|p_hat - p| at k = H (W)")
    ax.set_title("Error distribution at the last horizon (outliers hidden)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _plot_trace(power: np.ndarray, preds: dict[str, np.ndarray], horizon: int, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.constants import CONTROL_STEP_S
    from rfwm.infra.io import save_figure
    t = np.arange(power.shape[0]) * CONTROL_STEP_S
    fig, ax = plt.subplots(figsize=(10, 3.6))
    ax.plot(t, power, "k", lw=1.2, label="target p_t")
    for n, p in preds.items():
        ax.plot(t[horizon:], p[:-horizon, -1], lw=0.8, label=f"{n}: p_hat(t | t-{horizon})")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("uplink power (W)")
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _load_sweeps(root: Path) -> dict:
    """sweep_<repr>_<param>.json files of rfwm sweep-wjepa -> {"<repr>_<param>": rows}."""
    files = sorted(root.glob("sweep_*_*.json"))
    if not files:
        raise InputError(f"{root}: no sweep_<repr>_<param>.json files (run rfwm sweep-wjepa -o {root})")
    out = {}
    for f in files:
        try:
            d = json.loads(f.read_text())
            out[f"{d['repr']}_{d['param']}"] = [{k: r[k] for k in ("value", "L_P_H", "L_P_H_std", "T_G_ms")}
                                                for r in d["rows"]]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{f}: not a sweep-wjepa result ({type(exc).__name__})") from None
    return out


def _plot_sweeps(sweeps: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    fig, axes = plt.subplots(1, len(sweeps), figsize=(4.2 * len(sweeps), 3.6), squeeze=False)
    for ax, (name, rows) in zip(axes[0], sweeps.items()):
        v = [r["value"] for r in rows]
        ax.plot(v, [r["L_P_H"] for r in rows], "o-", label="L_P at H (W)")
        ax.set_xlabel(name.split("_", 1)[1])
        ax.set_ylabel("L_P at H (W)")
        ax2 = ax.twinx()
        ax2.plot(v, [r["T_G_ms"] for r in rows], "s:", c="tab:red")
        ax2.set_ylabel("T_G (ms)", color="tab:red")
        ax.set_title(name.replace("_", " vs "))
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


@click.command("eval-wjepa")
@click.option("--model", "model_paths", type=click.Path(path_type=Path), multiple=True,
              help="W-JEPA checkpoint(s) [default: the shipped models/wjepa_*.pt, conditioned and unconditioned].")
@click.option("--data", "data_dir", type=click.Path(path_type=Path), default=None,
              help="Held-out episode directory [default: collect fresh laps with --seed].")
@click.option("--latents", "latents_dir", type=click.Path(path_type=Path), default=None,
              help="C-JEPA latents of --data (from rfwm latents).")
@click.option("--scenario", default="E1", show_default=True, help="Scenario of freshly collected held-out laps.")
@click.option("--controller", default="pid-eps", show_default=True, help="Controller of the held-out laps.")
@click.option("--episodes", type=int, default=2, show_default=True, help="Held-out laps to collect.")
@click.option("--max-steps", type=int, default=3000, show_default=True)
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@click.option("--cjepa", "cjepa_path", type=click.Path(path_type=Path), default=None,
              help="C-JEPA for the held-out latents [default: models/cjepa_e1.pt].")
@click.option("--sweeps", "sweeps_dir", type=click.Path(path_type=Path), default=None,
              help="Directory of rfwm sweep-wjepa results to fold into metrics.json and sweeps.png "
                   "(L_P and T_G vs L, m, tau).")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output directory.")
@seed_option
@user_errors
def eval_wjepa_cmd(model_paths, data_dir, latents_dir, scenario, controller, episodes, max_steps, spacing, cjepa_path,
                   sweeps_dir, output, seed):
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
    import torch

    from rfwm.infra.io import atomic_path, save_json
    from rfwm.wjepa.dataset import episode_files, load_episode_csi
    from rfwm.wjepa.evaluate import (baseline_errors, generation_time_ms, model_episodes, power_traces,
                                     step_time_ms, summarize, wjepa_errors)
    from rfwm.wjepa.model_io import load_wjepa

    from rfwm.cli.cjepa import DEFAULT_MODEL

    torch.set_num_threads(1)
    if episodes < 1 or max_steps < 1:
        raise InputError(f"--episodes and --max-steps must be >= 1, got {episodes}, {max_steps}")
    if (data_dir is None) != (latents_dir is None):
        raise InputError("give both --data and --latents, or neither (fresh held-out laps are collected)")
    sweeps = _load_sweeps(Path(sweeps_dir)) if sweeps_dir is not None else None
    if not model_paths:
        model_paths = [shipped_model(k, c) for k in REPR_NAMES for c in (True, False)
                       if c or shipped_model(k, c).exists()]
    loaded = {}
    for p in model_paths:
        m = load_wjepa(p)
        name = m.repr_cfg.kind + ("" if m.model.cfg.conditioned else "_unconditioned")
        if name in loaded:
            raise InputError(f"{p}: two models named {name!r} (same representation and conditioning)")
        loaded[name] = m
    horizons = {m.horizon for m in loaded.values()}
    if len(horizons) != 1:
        raise InputError(f"models have different horizons {sorted(horizons)}")
    H = horizons.pop()
    output.mkdir(parents=True, exist_ok=True)
    if data_dir is None:
        train_seeds = set()
        for m in loaded.values():
            train_seeds.update(m.meta.get("train_reset_seeds", []))
        clash = sorted(train_seeds & set(range(seed, seed + episodes)))
        if clash:
            raise InputError(f"--seed {seed}: held-out reset seeds {clash} were used for training; pick another --seed")
        data_dir, latents_dir = collect_heldout(output, scenario, controller, episodes, max_steps, spacing, seed,
                                                Path(cjepa_path or DEFAULT_MODEL), H)
    pairs = episode_files(data_dir, latents_dir)
    powers = [load_episode_csi(ep)[1].astype(np.float64) for ep, _ in pairs]
    metrics: dict = {"horizon": H, "step_s": CONTROL_STEP_S, "units": "W", "seed": seed, "heldout": {
        "data": str(data_dir), "latents": str(latents_dir), "episodes": len(pairs),
        "steps": int(sum(p.shape[0] for p in powers))}}
    errors: dict[str, np.ndarray] = {}
    traces: dict[str, np.ndarray] = {}
    csi0, _ = load_episode_csi(pairs[0][0])
    with np.load(pairs[0][1], allow_pickle=False) as z:
        h0, z0 = z["h_imag"].astype(np.float32), z["z_imag"]
    with click.progressbar(list(loaded.items()), label="evaluating", file=sys.stderr) as bar:
        for name, m in bar:
            eps = model_episodes(m, pairs)
            errors[name] = wjepa_errors(m, eps)
            metrics[name] = summarize(errors[name]) | {
                "model": str(model_paths[list(loaded).index(name)]), "repr": m.repr_cfg.to_dict(),
                "T_G_ms": generation_time_ms(m, csi0), "step_ms": step_time_ms(m, csi0, h0, z0)}
            if m.model.cfg.conditioned:
                traces[name] = power_traces(m, eps[0])
    ref = next(iter(loaded.values()))
    ar_coef = np.asarray(ref.meta["linear_ar"]["coef"])
    for name, err in baseline_errors(powers, H, ar_coef).items():
        errors[name] = err
        metrics[name] = summarize(err)
    metrics["linear_ar"]["order"] = int(ref.meta["linear_ar"]["order"])
    lv = metrics["last_value"]["L_P"][-1]
    cond = [n for n in loaded if not n.endswith("_unconditioned")]
    summary = {}
    if cond:
        best = min(cond, key=lambda n: metrics[n]["L_P"][-1])
        summary = {"best": best, "best_L_P_H": metrics[best]["L_P"][-1], "last_value_L_P_H": lv,
                   "reduction_vs_last_value_H": 1.0 - metrics[best]["L_P"][-1] / lv,
                   "goal_30pct_met": bool(metrics[best]["L_P"][-1] <= 0.7 * lv)}
        summary["conditioning_gain_H"] = {n: metrics[f"{n}_unconditioned"]["L_P"][-1] - metrics[n]["L_P"][-1]
                                          for n in cond if f"{n}_unconditioned" in metrics}
    metrics["summary"] = summary
    if sweeps is not None:
        metrics["sweeps"] = sweeps
        _plot_sweeps(sweeps, output / "sweeps.png")
    save_json(output / "metrics.json", metrics)
    names = list(errors)
    with atomic_path(output / "metrics.csv") as tmp:
        tmp.write_text("name," + ",".join(f"L_P_k{k}" for k in range(1, H + 1)) + "\n" + "\n".join(
            n + "," + ",".join(f"{v:.6g}" for v in metrics[n]["L_P"]) for n in names) + "\n")
    _plot_horizons(metrics, names, H, output / "prediction_error.png")
    _plot_error_boxes(errors, output / "error_boxes.png")
    _plot_trace(powers[0], traces, H, output / "power_trace.png")
    write_sidecar(output / "eval-wjepa", "eval-wjepa", {
        "models": [str(p) for p in model_paths], "scenario": scenario, "controller": controller, "episodes": episodes,
        "max_steps": max_steps, "spacing": spacing, "seed": seed}, {"summary": summary})
    for n in names:
        click.echo(f"{n:28s} L_P(k=1..{H}) = " + " ".join(f"{v:.4f}" for v in metrics[n]["L_P"]) + " W")
    if summary:
        click.echo(f"best {summary['best']}: {100 * summary['reduction_vs_last_value_H']:.0f}% lower L_P than last value "
                   f"at H={H}")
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

    from rfwm.cli.cjepa import DEFAULT_MODEL
    from rfwm.cli.common import parse_int_list

    if param == "L" and kind != "spectrogram" or param == "m" and kind != "pi":
        raise InputError(f"--param {param} does not apply to --repr {kind}")
    vals = parse_int_list(values, "values")
    clash = sorted(set(reset_seeds(data_dir)) & set(range(heldout_seed, heldout_seed + episodes)))
    if clash:
        raise InputError(f"--heldout-seed {heldout_seed}: reset seeds {clash} were used for training")
    output.mkdir(parents=True, exist_ok=True)
    cjepa = Path(json.loads((Path(latents_dir) / "latents.json").read_text()).get("model", DEFAULT_MODEL)) \
        if (Path(latents_dir) / "latents.json").exists() else DEFAULT_MODEL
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
    click.echo(f"wrote {stem.with_suffix('.json')}")
