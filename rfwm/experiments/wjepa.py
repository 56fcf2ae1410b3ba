"""W-JEPA runs: train the wireless predictor on collected episodes and their C-JEPA
latents, and evaluate uplink-power prediction on held-out laps against the baselines.

Example::

    from pathlib import Path
    from rfwm.experiments.wjepa import TrainWJEPASpec, train_wjepa

    spec = TrainWJEPASpec.from_dict({"repr": "spectrogram", "data": "data/e1", "latents": "data/e1_latents",
                                     "segment_length": 8}).validate()
    result = train_wjepa(spec, Path("wjepa_spectrogram.pt"))
    result["val_L_P"]["wjepa"][-1]                     # validation L_P at k = H, W
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.experiments.cjepa import EPISODE_MAX_STEPS, SPACING_HELP, AtlasProgress, LatentsSpec, Progress
from rfwm.experiments.common import check_output_path, seed_param, write_history_csv, write_sidecar
from rfwm.experiments.radio import DEFAULT_SCENARIO
from rfwm.experiments.spec import Spec, param
from rfwm.infra.errors import InputError
from rfwm.wjepa.features import REPRESENTATIONS, ReprConfig

REPR_NAMES = REPRESENTATIONS  # ("csi", "spectrogram", "pi")


@dataclass(frozen=True)
class TrainWJEPASpec(Spec):
    """``rfwm train-wjepa``: one W-JEPA on collected episodes and their C-JEPA latents.
    Representation defaults are :class:`ReprConfig`'s; the training defaults are the home
    of :class:`rfwm.wjepa.trainer.TrainConfig`'s."""

    repr: str = param(
        ReprConfig.kind,
        "Wireless observation q_t: raw CSI, spectrogram image or persistence image.",
        choices=REPR_NAMES,
    )
    data: Path | None = param(None, "Episode directory from rfwm collect; none: the default E1 data set.")
    latents: Path | None = param(None, "C-JEPA latents of those episodes from rfwm latents.")
    episodes: int = param(
        16, "Laps of the default E1 data set (collected once and cached when no --data is given).", minimum=2
    )
    window_length: int = param(
        ReprConfig.window_length, "Window tau of CSI history (35 ms steps) for spectrogram / PI.", minimum=1
    )
    segment_length: int = param(ReprConfig.segment_length, "Spectrogram segment length L.", minimum=1)
    hop: int | None = param(None, "Spectrogram hop; none: L/2.", minimum=1)
    dim: int = param(ReprConfig.dim, "PI delay-embedding dimension m.", minimum=1)
    delay: int = param(ReprConfig.delay, "PI delay-embedding lag.", minimum=1)
    pixels: int = param(ReprConfig.pixels, "PI image side (pixels x pixels).", minimum=1)
    epochs: int = param(20, "Training epochs.", minimum=1)
    batch: int = param(100, "Training windows per batch.", minimum=1)
    lr: float = param(1e-3, "AdamW learning rate (the paper's 5e-3 oscillated here, see README).")
    lr_decay: float = param(0.97, "Learning-rate decay per epoch.", maximum=1)
    weight_decay: float = param(3e-3, "AdamW weight decay.", minimum=0)
    ema: float = param(0.99, "EMA decay of the target encoder.", minimum=0)
    horizon: int = param(LatentsSpec.horizon, "Prediction horizon H (steps).", minimum=1)
    condition: bool = param(
        True,
        "Condition the predictor on the C-JEPA latents (h, z); --no-condition is the ablation.",
        flag="--condition/--no-condition",
    )
    val_episodes: int = param(2, "Last N episodes held out for model selection and the AR order.")
    threads: int = param(1, "Torch threads.", minimum=1)
    resume: bool = param(False, "Continue from OUTPUT's .ckpt.pt (same settings).")
    no_cache: bool = param(False, "Recompute representations instead of using the cache.")
    seed: int = seed_param()

    def validate(self) -> "TrainWJEPASpec":
        super().validate()
        if (self.data is None) != (self.latents is None):
            raise InputError("give both --data and --latents, or neither (the default E1 data set is used)")
        if not (self.lr > 0 and self.lr_decay > 0 and self.ema < 1):
            raise InputError(
                f"need --lr > 0, 0 < --lr-decay <= 1, --weight-decay >= 0, 0 <= --ema < 1; "
                f"got {self.lr}, {self.lr_decay}, {self.weight_decay}, {self.ema}"
            )
        return self

    def repr_config(self) -> ReprConfig:
        """The validated representation config (hop None: L/2)."""
        return repr_config(
            self.repr, self.window_length, self.segment_length, self.hop, self.dim, self.delay, self.pixels
        )

    def train_config(self):
        """The :class:`rfwm.wjepa.trainer.TrainConfig` of this run."""
        from rfwm.wjepa.trainer import TrainConfig

        return TrainConfig(
            epochs=self.epochs,
            batch=self.batch,
            lr=self.lr,
            lr_decay=self.lr_decay,
            weight_decay=self.weight_decay,
            ema=self.ema,
            threads=self.threads,
        )


@dataclass(frozen=True)
class EvalWJEPASpec(Spec):
    """``rfwm eval-wjepa``: power-prediction error L_P per horizon on held-out laps."""

    model: tuple[Path, ...] = param(
        (), "W-JEPA checkpoint(s) (repeatable); none: the shipped wjepa_<repr> models, conditioned and unconditioned."
    )
    data: Path | None = param(None, "Held-out episode directory; none: collect fresh laps with --seed.")
    latents: Path | None = param(None, "C-JEPA latents of --data (from rfwm latents).")
    scenario: str = param(DEFAULT_SCENARIO, "Scenario of freshly collected held-out laps.")
    controller: str = param("pid-eps", "Controller of the held-out laps.")
    episodes: int = param(2, "Held-out laps to collect.", minimum=1)
    max_steps: int = param(EPISODE_MAX_STEPS, "Step limit per held-out lap (35 ms each).", minimum=1)
    spacing: float | None = param(None, SPACING_HELP)
    cjepa: Path | None = param(None, "C-JEPA for the held-out latents; none: the shipped cjepa_e1.")
    sweeps: Path | None = param(
        None,
        "Directory of rfwm sweep-wjepa results to fold into metrics.json and sweeps.png (L_P and T_G vs L, m, tau).",
    )
    seed: int = seed_param()

    def validate(self) -> "EvalWJEPASpec":
        super().validate()
        if (self.data is None) != (self.latents is None):
            raise InputError("give both --data and --latents, or neither (fresh held-out laps are collected)")
        return self


def repr_config(
    kind: str, window_length: int, segment_length: int, hop: int | None, dim: int, delay: int, pixels: int
) -> ReprConfig:
    """A validated :class:`ReprConfig`; ``hop`` None is half the segment length."""
    return ReprConfig(
        kind=kind,
        window_length=window_length,
        segment_length=segment_length,
        hop=hop if hop is not None else max(segment_length // 2, 1),
        dim=dim,
        delay=delay,
        pixels=pixels,
        pixel_size=1.0 / pixels,
    ).validate()


def shipped_wjepa(kind: str, conditioned: bool = True) -> Path:
    """The shipped ``wjepa_<kind>`` (or ``wjepa_<kind>_unconditioned``) model."""
    from rfwm.infra.model_registry import shipped_model

    return shipped_model(f"wjepa_{kind}{'' if conditioned else '_unconditioned'}")


# ---------------------------------------------------------------- training


def train_wjepa(
    spec: TrainWJEPASpec,
    output: Path,
    *,
    progress: Progress | None = None,
    on_batch: Callable[[int, int], None] | None = None,
    on_epoch: Callable[[dict], None] | None = None,
    on_status: Callable[[str], None] | None = None,
    data_progress: Callable[[int], None] | None = None,
    atlas_progress: AtlasProgress | None = None,
) -> dict:
    """Train one W-JEPA into ``output`` (.pt: best-validation weights, torch weights_only).

    Also writes ``output``.ckpt.pt (every epoch; ``spec.resume`` continues from it),
    ``output``.json (params, results, spec), ``<stem>_metrics.csv`` and ``<stem>_curves.png``.
    Returns the sidecar's results (val_L_P per horizon for W-JEPA, last value and linear AR;
    linear_ar, best_epoch, train_seconds, seconds_per_epoch, cjepa, cjepa_sha256) and ``params``.

    Callbacks (all optional): ``progress(n)`` n more batches; ``on_batch(done, total)`` the
    batches of the current epoch; ``on_epoch(row)`` the epoch's losses (epoch, L_P, L_W, var,
    seconds, val_L_P_H, ...); ``on_status(text)`` data-preparation messages. Without
    ``spec.data`` the default E1 data set (:mod:`rfwm.experiments.default_data`) is used,
    collected first if it is not cached: ``data_progress(1)`` per step collected.
    """
    from rfwm.wjepa.model_io import load_wjepa
    from rfwm.wjepa.run import train

    check_output_path(output, (".pt",))
    spec.validate()
    repr_cfg, tcfg = spec.repr_config(), spec.train_config()
    if spec.data is None:
        from rfwm.experiments.default_data import default_dataset

        data, latents = default_dataset(
            spec.episodes, spec.horizon, progress=data_progress, atlas_progress=atlas_progress, on_status=on_status
        )
        spec = spec.replace(data=data, latents=latents)
    output.parent.mkdir(parents=True, exist_ok=True)
    last = 0  # batches of the current epoch already reported

    def batch_tick(done: int, total: int) -> None:
        nonlocal last
        if progress is not None:
            progress(done - last)
        last = done
        if on_batch is not None:
            on_batch(done, total)

    def epoch_end(row: dict) -> None:
        nonlocal last
        last = 0
        if on_epoch is not None:
            on_epoch(row)

    meta = train(
        spec.data,
        spec.latents,
        output,
        repr_cfg,
        tcfg,
        conditioned=spec.condition,
        horizon=spec.horizon,
        val_episodes=spec.val_episodes,
        seed=spec.seed,
        resume=spec.resume,
        use_cache=not spec.no_cache,
        on_epoch=epoch_end,
        on_batch=batch_tick,
        progress=on_status,
    )
    stem = output.with_suffix("")
    params = {
        "repr": load_wjepa(output).repr_cfg.to_dict(),
        "train": tcfg.to_dict(),
        "conditioned": spec.condition,
        "horizon": spec.horizon,
        "data": str(spec.data),
        "latents": str(spec.latents),
        "val_episodes": spec.val_episodes,
        "seed": spec.seed,
        "spec": spec.to_dict(),
    }
    results = {
        k: meta[k]
        for k in ("val_L_P", "linear_ar", "best_epoch", "train_seconds", "seconds_per_epoch", "cjepa", "cjepa_sha256")
        if k in meta
    }
    write_sidecar(output, "train-wjepa", params, results)
    write_history_csv(meta["history"], Path(f"{stem}_metrics.csv"))
    plot_training(
        meta["history"],
        Path(f"{stem}_curves.png"),
        f"W-JEPA ({spec.repr}{'' if spec.condition else ', unconditioned'})",
    )
    return results | {"params": params}


def plot_training(history: list[dict], path: Path, title: str) -> None:
    """Train / validation L_P and the latent and variance losses per epoch, as a PNG."""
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


# ---------------------------------------------------------------- held-out laps


def collect_heldout(
    output: Path,
    scenario: str,
    controller: str,
    episodes: int,
    max_steps: int,
    spacing: float | None,
    seed: int,
    cjepa_path: Path,
    horizon: int,
    *,
    progress: Progress | None = None,
    atlas_progress: AtlasProgress | None = None,
) -> tuple[Path, Path]:
    """Fresh laps (reset seeds SEED..SEED+N-1) and their C-JEPA latents under
    ``output``/heldout/{episodes,latents}; returns those two directories. Files already
    there are reused (the directory is keyed by its settings in heldout.json).
    ``progress(1)`` per environment step collected."""
    from rfwm.cjepa.agent import episode_latent_arrays
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.experiments.data import make_env
    from rfwm.infra.io import file_sha256, save_json, save_npz
    from rfwm.sim_bridge.robot.rollout import Policy, run_episode

    root = output / "heldout"
    data, lat = root / "episodes", root / "latents"
    settings = {
        "scenario": scenario,
        "controller": controller,
        "episodes": episodes,
        "max_steps": max_steps,
        "spacing": spacing,
        "seed": seed,
        "cjepa_sha256": file_sha256(cjepa_path),
        "horizon": horizon,
    }
    cfg_path = root / "heldout.json"
    if cfg_path.exists() and json.loads(cfg_path.read_text()) != settings:
        raise InputError(f"{root}: holds held-out laps collected with other settings ({cfg_path}); use a new -o")
    data.mkdir(parents=True, exist_ok=True)
    lat.mkdir(parents=True, exist_ok=True)
    save_json(cfg_path, settings)
    env = model = None
    step = (lambda t: progress(1)) if progress is not None else None
    try:
        for i in range(episodes):
            ep, lp = data / f"episode_{i:04d}.npz", lat / f"episode_{i:04d}.npz"
            if not ep.exists():
                env = env or make_env(scenario, None, controller, max_steps, spacing, atlas_progress=atlas_progress)
                policy = Policy(controller, env, np.random.default_rng([seed, i]))
                save_npz(ep, **run_episode(env, policy, seed + i, max_steps, on_step=step))
            if not lp.exists():
                model = model or model_from_checkpoint(cjepa_path)[0]
                with np.load(ep, allow_pickle=False) as z:
                    obs, actions = z["obs"], z["action"]
                save_npz(lp, **episode_latent_arrays(model, obs, actions, horizon))
    finally:
        if env is not None:
            env.close()
    return data, lat


# ---------------------------------------------------------------- evaluation


def evaluate_wjepa(
    spec: EvalWJEPASpec,
    output: Path,
    *,
    progress: Progress | None = None,
    lap_progress: Progress | None = None,
    atlas_progress: AtlasProgress | None = None,
) -> dict:
    """L_P per horizon of each model (``spec.model``, default the shipped ones) and of the
    baselines (last value, linear AR fitted on the models' training laps) on held-out laps:
    ``spec.data``/``spec.latents``, or fresh laps (reset seeds SEED.., refused where they
    overlap the training seeds) collected under ``output``/heldout/.

    Writes ``output``/metrics.json (returned: per name L_P and L_P_std over k = 1..H in W,
    T_G_ms and step_ms per model; ``summary``; ``sweeps`` with ``spec.sweeps``),
    metrics.csv, prediction_error.png, error_boxes.png, power_trace.png (sweeps.png) and
    eval-wjepa.json. ``progress(1)`` per model evaluated, ``lap_progress(1)`` per step of
    a held-out lap collected.
    """
    import torch

    torch.set_num_threads(1)
    sweeps = load_sweeps(Path(spec.sweeps)) if spec.sweeps is not None else None
    paths, loaded = _load_models(spec.model)
    H = _common_horizon(loaded)
    output.mkdir(parents=True, exist_ok=True)
    data_dir, latents_dir = spec.data, spec.latents
    if data_dir is None:
        data_dir, latents_dir = _fresh_heldout(spec, output, loaded, H, lap_progress, atlas_progress)
    metrics, errors, traces, powers = _score(loaded, paths, data_dir, latents_dir, H, spec.seed, progress)
    metrics["summary"] = _summary(metrics, loaded)
    if sweeps is not None:
        metrics["sweeps"] = sweeps
        plot_sweeps(sweeps, output / "sweeps.png")
    _write_eval(output, metrics, errors, traces, powers[0], H)
    write_sidecar(
        output / "eval-wjepa",
        "eval-wjepa",
        {
            "models": [str(p) for p in paths],
            "scenario": spec.scenario,
            "controller": spec.controller,
            "episodes": spec.episodes,
            "max_steps": spec.max_steps,
            "spacing": spec.spacing,
            "seed": spec.seed,
            "spec": spec.to_dict(),
        },
        {"summary": metrics["summary"]},
    )
    return metrics


def default_wjepa_models() -> list[Path]:
    """The shipped W-JEPA models: each representation conditioned, and unconditioned where shipped."""
    out = []
    for kind in REPR_NAMES:
        out.append(shipped_wjepa(kind, True))
        try:
            out.append(shipped_wjepa(kind, False))
        except InputError:
            pass
    return out


def _load_models(model_paths: tuple[Path, ...]) -> tuple[list[Path], dict]:
    """(paths, {name: LoadedWJEPA}); name is the representation (+ ``_unconditioned``)."""
    from rfwm.wjepa.model_io import load_wjepa

    paths = list(model_paths) or default_wjepa_models()
    loaded = {}
    for p in paths:
        m = load_wjepa(p)
        name = m.repr_cfg.kind + ("" if m.model.cfg.conditioned else "_unconditioned")
        if name in loaded:
            raise InputError(f"{p}: two models named {name!r} (same representation and conditioning)")
        loaded[name] = m
    return paths, loaded


def _common_horizon(loaded: dict) -> int:
    horizons = {m.horizon for m in loaded.values()}
    if len(horizons) != 1:
        raise InputError(f"models have different horizons {sorted(horizons)}")
    return horizons.pop()


def _fresh_heldout(spec: EvalWJEPASpec, output: Path, loaded: dict, horizon: int, lap_progress, atlas_progress):
    """Collect held-out laps whose reset seeds none of the models trained on."""
    from rfwm.infra.model_registry import shipped_model

    train_seeds = set()
    for m in loaded.values():
        train_seeds.update(m.meta.get("train_reset_seeds", []))
    clash = sorted(s for s in train_seeds if spec.seed <= s < spec.seed + spec.episodes)
    if clash:
        raise InputError(
            f"--seed {spec.seed}: held-out reset seeds {clash} were used for training; pick another --seed"
        )
    cjepa = Path(spec.cjepa) if spec.cjepa is not None else shipped_model("cjepa_e1")
    return collect_heldout(
        output,
        spec.scenario,
        spec.controller,
        spec.episodes,
        spec.max_steps,
        spec.spacing,
        spec.seed,
        cjepa,
        horizon,
        progress=lap_progress,
        atlas_progress=atlas_progress,
    )


def _score(
    loaded: dict, paths: list[Path], data_dir: Path, latents_dir: Path, H: int, seed: int, progress: Progress | None
):
    """Per-step absolute errors (N, H) of every model and baseline on the held-out laps.
    Returns (metrics, errors, power traces of the conditioned models on lap 0, powers)."""
    from rfwm.infra.constants import CONTROL_STEP_S
    from rfwm.wjepa.dataset import episode_files, load_episode_csi
    from rfwm.wjepa.evaluate import (
        baseline_errors,
        generation_time_ms,
        model_episodes,
        power_traces,
        step_time_ms,
        summarize,
        wjepa_errors,
    )

    pairs = episode_files(data_dir, latents_dir)
    powers = [load_episode_csi(ep)[1].astype(np.float64) for ep, _ in pairs]
    metrics: dict = {
        "horizon": H,
        "step_s": CONTROL_STEP_S,
        "units": "W",
        "seed": seed,
        "heldout": {
            "data": str(data_dir),
            "latents": str(latents_dir),
            "episodes": len(pairs),
            "steps": int(sum(p.shape[0] for p in powers)),
        },
    }
    errors: dict[str, np.ndarray] = {}
    traces: dict[str, np.ndarray] = {}
    csi0, _ = load_episode_csi(pairs[0][0])
    with np.load(pairs[0][1], allow_pickle=False) as z:
        h0, z0 = z["h_imag"].astype(np.float32), z["z_imag"]
    for (name, m), path in zip(loaded.items(), paths):
        eps = model_episodes(m, pairs)
        errors[name] = wjepa_errors(m, eps)
        metrics[name] = summarize(errors[name]) | {
            "model": str(path),
            "repr": m.repr_cfg.to_dict(),
            "T_G_ms": generation_time_ms(m, csi0),
            "step_ms": step_time_ms(m, csi0, h0, z0),
        }
        if m.model.cfg.conditioned:
            traces[name] = power_traces(m, eps[0])
        if progress is not None:
            progress(1)
    ref = next(iter(loaded.values()))
    for name, err in baseline_errors(powers, H, np.asarray(ref.meta["linear_ar"]["coef"])).items():
        errors[name] = err
        metrics[name] = summarize(err)
    metrics["linear_ar"]["order"] = int(ref.meta["linear_ar"]["order"])
    return metrics, errors, traces, powers


def _summary(metrics: dict, loaded: dict) -> dict:
    """The best conditioned model at k = H, its reduction vs last value, the conditioning gains."""
    lv = metrics["last_value"]["L_P"][-1]
    cond = [n for n in loaded if not n.endswith("_unconditioned")]
    if not cond:
        return {}
    best = min(cond, key=lambda n: metrics[n]["L_P"][-1])
    summary = {
        "best": best,
        "best_L_P_H": metrics[best]["L_P"][-1],
        "last_value_L_P_H": lv,
        "reduction_vs_last_value_H": 1.0 - metrics[best]["L_P"][-1] / lv,
        "goal_30pct_met": bool(metrics[best]["L_P"][-1] <= 0.7 * lv),
    }
    summary["conditioning_gain_H"] = {
        n: metrics[f"{n}_unconditioned"]["L_P"][-1] - metrics[n]["L_P"][-1]
        for n in cond
        if f"{n}_unconditioned" in metrics
    }
    return summary


def predictor_names(metrics: dict) -> list[str]:
    """The models and baselines of an :func:`evaluate_wjepa` result, in evaluation order."""
    return [k for k, v in metrics.items() if isinstance(v, dict) and "L_P" in v]


def _write_eval(output: Path, metrics: dict, errors: dict, traces: dict, power0: np.ndarray, H: int) -> None:
    from rfwm.infra.io import atomic_path, save_json

    save_json(output / "metrics.json", metrics)
    names = list(errors)
    with atomic_path(output / "metrics.csv") as tmp:
        tmp.write_text(
            "name,"
            + ",".join(f"L_P_k{k}" for k in range(1, H + 1))
            + "\n"
            + "\n".join(n + "," + ",".join(f"{v:.6g}" for v in metrics[n]["L_P"]) for n in names)
            + "\n"
        )
    plot_horizons(metrics, names, H, output / "prediction_error.png")
    plot_error_boxes(errors, output / "error_boxes.png")
    plot_trace(power0, traces, H, output / "power_trace.png")


def load_sweeps(root: Path) -> dict:
    """sweep_<repr>_<param>.json files of rfwm sweep-wjepa -> {"<repr>_<param>": rows}."""
    files = sorted(root.glob("sweep_*_*.json"))
    if not files:
        raise InputError(f"{root}: no sweep_<repr>_<param>.json files (run rfwm sweep-wjepa -o {root})")
    out = {}
    for f in files:
        try:
            d = json.loads(f.read_text())
            out[f"{d['repr']}_{d['param']}"] = [
                {k: r[k] for k in ("value", "L_P_H", "L_P_H_std", "T_G_ms")} for r in d["rows"]
            ]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{f}: not a sweep-wjepa result ({type(exc).__name__})") from None
    return out


# ---------------------------------------------------------------- figures


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_horizons(metrics: dict, names: list[str], horizon: int, path: Path) -> None:
    """L_P vs prediction horizon k for each name (baselines dashed, unconditioned dotted)."""
    from rfwm.infra.io import save_figure

    plt = _pyplot()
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


def plot_error_boxes(errors: dict[str, np.ndarray], path: Path) -> None:
    """Box plot of the absolute errors at k = H per name."""
    from rfwm.infra.io import save_figure

    plt = _pyplot()
    names = list(errors)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.boxplot([errors[n][:, -1] for n in names], showfliers=False)
    ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("|p_hat - p| at k = H (W)")
    ax.set_title("Error distribution at the last horizon (outliers hidden)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def plot_trace(power: np.ndarray, preds: dict[str, np.ndarray], horizon: int, path: Path) -> None:
    """The target power of one lap and each model's H-step-ahead prediction vs time."""
    from rfwm.infra.constants import CONTROL_STEP_S
    from rfwm.infra.io import save_figure

    plt = _pyplot()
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


def plot_sweeps(sweeps: dict, path: Path) -> None:
    """L_P at H and T_G vs each swept parameter, one panel per sweep."""
    from rfwm.infra.io import save_figure

    plt = _pyplot()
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
