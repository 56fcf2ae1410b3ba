"""End-to-end W-JEPA training job: data, split, normalisation, epochs with atomic
checkpoints and resume, the AR baseline fitted on the same training laps."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from rfwm.experiments.wjepa import TrainWJEPASpec
from rfwm.infra.checkpoints import checkpoint_errors, load_checkpoint, save_checkpoint
from rfwm.infra.errors import InputError
from rfwm.wjepa.baselines import horizon_errors, predict_last_value, predict_linear_ar, select_ar
from rfwm.wjepa.dataset import episode_files, load_episode, load_episode_csi
from rfwm.wjepa.features import ReprConfig, fit_pi_grid
from rfwm.wjepa.model_io import build_model, model_record
from rfwm.wjepa.trainer import CHECKPOINT_FORMAT, TrainConfig, Trainer, episode_errors

RESUME_FORMAT = CHECKPOINT_FORMAT + "+resume"


def _latents_info(latents_dir: Path) -> dict:
    p = Path(latents_dir) / "latents.json"
    try:
        return json.loads(p.read_text()) if p.exists() else {}
    except (OSError, ValueError):
        return {}


def reset_seeds(data_dir: Path) -> list[int]:
    """The environment reset seeds of a collected directory (from its index.json)."""
    p = Path(data_dir) / "index.json"
    try:
        index = json.loads(p.read_text()) if p.exists() else {}
        return sorted(int(v["seed"]) for v in index.values() if "seed" in v)
    except (OSError, ValueError, TypeError):
        return []


def prepare(
    data_dir: Path,
    latents_dir: Path,
    repr_cfg: ReprConfig,
    horizon: int,
    val_episodes: int,
    use_cache: bool = True,
    progress: Callable[[str], None] | None = None,
):
    """Load and split the episodes; fit the persistence-image grid on the training split."""
    pairs = episode_files(data_dir, latents_dir)
    if val_episodes < 0 or val_episodes >= len(pairs):
        raise InputError(
            f"--val-episodes must be in [0, {len(pairs) - 1}] for {len(pairs)} episode(s), got {val_episodes}"
        )
    n_train = len(pairs) - val_episodes
    if repr_cfg.kind == "pi" and repr_cfg.birth_range == (0.0, 1.0):
        repr_cfg = fit_pi_grid([load_episode_csi(p[0])[0] for p in pairs[:n_train]], repr_cfg)
    eps = []
    for i, (ep, lat) in enumerate(pairs):
        if progress is not None:
            progress(f"representations {i + 1}/{len(pairs)}")
        eps.append(load_episode(ep, lat, repr_cfg, horizon, use_cache))
    return repr_cfg, eps[:n_train], eps[n_train:], pairs


def train(
    data_dir: Path,
    latents_dir: Path,
    output: Path,
    repr_cfg: ReprConfig,
    train_cfg: TrainConfig,
    *,
    conditioned: bool = TrainWJEPASpec.condition,
    horizon: int = TrainWJEPASpec.horizon,
    val_episodes: int = TrainWJEPASpec.val_episodes,
    seed: int = TrainWJEPASpec.seed,
    resume: bool = False,
    use_cache: bool = True,
    on_epoch: Callable[[dict], None] | None = None,
    on_batch: Callable[[int, int], None] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Train one W-JEPA; write ``output`` (best-validation weights) and ``output.ckpt.pt``
    (every epoch, for ``resume``). Returns the metadata stored in the checkpoint."""
    torch.set_num_threads(train_cfg.threads)
    ckpt = output.with_suffix(".ckpt.pt")
    repr_cfg, tr_eps, val_eps, pairs = prepare(
        data_dir, latents_dir, repr_cfg.validate(), horizon, val_episodes, use_cache, progress
    )
    torch.manual_seed(seed)
    model = build_model(repr_cfg, _csi_shape(pairs[0][0]), conditioned, horizon)
    trainer = Trainer(model, train_cfg, tr_eps, val_eps)
    rng = np.random.default_rng(seed)
    seconds = 0.0
    if resume and not ckpt.exists():
        raise InputError(f"{ckpt}: expected a checkpoint to resume from (--resume), got no such file")
    if resume:
        st = load_checkpoint(ckpt, RESUME_FORMAT, keys=("run", "trainer", "numpy_rng", "torch_rng", "seconds"))
        if st["run"] != _run_key(repr_cfg, train_cfg, conditioned, horizon, val_episodes, seed, pairs):
            raise InputError(f"{ckpt}: was written by a run with other settings or data; remove it or drop --resume")
        with checkpoint_errors(ckpt, RESUME_FORMAT):
            trainer.load_state(st["trainer"])
            rng.bit_generator.state = st["numpy_rng"]
            torch.set_rng_state(st["torch_rng"])
            seconds = float(st["seconds"])
    else:
        trainer.fit_normalization(tr_eps)
    run_key = _run_key(repr_cfg, train_cfg, conditioned, horizon, val_episodes, seed, pairs)
    n_batches = len(trainer.sampler) // train_cfg.batch
    while trainer.epoch < train_cfg.epochs:
        t0 = time.perf_counter()
        done = 0

        def tick(n):
            nonlocal done
            done += n
            if on_batch is not None:
                on_batch(done, n_batches)

        row = trainer.run_epoch(rng, tick)
        seconds += time.perf_counter() - t0
        row["seconds"] = time.perf_counter() - t0
        save_checkpoint(
            ckpt,
            {
                "format": RESUME_FORMAT,
                "run": run_key,
                "trainer": trainer.state(),
                "numpy_rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "seconds": seconds,
            },
        )
        if on_epoch is not None:
            on_epoch(row)
    model.load_state_dict(trainer.best_state)
    meta = _evaluate_split(model, tr_eps, val_eps, horizon)
    meta.update(
        _run_metadata(
            train_cfg, trainer, data_dir, latents_dir, pairs, seed, conditioned, horizon, val_episodes, seconds
        )
    )
    save_checkpoint(output, model_record(model, repr_cfg, trainer.best_state, meta))
    return meta


def _run_metadata(
    train_cfg,
    trainer,
    data_dir: Path,
    latents_dir: Path,
    pairs,
    seed: int,
    conditioned: bool,
    horizon: int,
    val_episodes: int,
    seconds: float,
) -> dict:
    """What a trained model records about its run: settings, data, the C-JEPA its latents
    came from, the training history and timing."""
    latents_info = _latents_info(latents_dir)
    return {
        "train": train_cfg.to_dict(),
        "seed": seed,
        "conditioned": conditioned,
        "horizon": horizon,
        "data": str(data_dir),
        "latents": str(latents_dir),
        "episodes": [p[0].name for p in pairs],
        "train_reset_seeds": reset_seeds(data_dir),
        "val_episodes": val_episodes,
        "cjepa": latents_info.get("model"),
        "cjepa_sha256": latents_info.get("model_sha256"),
        "history": trainer.history,
        "train_seconds": seconds,
        "seconds_per_epoch": seconds / max(trainer.epoch, 1),
        "best_epoch": int(np.argmin([h.get("val_L_P_mean", h["L_P"]) for h in trainer.history]) + 1),
    }


def _csi_shape(episode_path: Path) -> tuple[int, int, int]:
    csi, _ = load_episode_csi(episode_path)
    return tuple(csi.shape[1:])


def _run_key(repr_cfg, train_cfg, conditioned, horizon, val_episodes, seed, pairs) -> str:
    train = {k: v for k, v in train_cfg.to_dict().items() if k != "epochs"}  # resume may extend a run
    return json.dumps(
        {
            "repr": repr_cfg.to_dict(),
            "train": train,
            "conditioned": conditioned,
            "horizon": horizon,
            "val": val_episodes,
            "seed": seed,
            "files": [[str(a), a.stat().st_size] for a, _ in pairs],
        },
        sort_keys=True,
    )


def _evaluate_split(model, tr_eps, val_eps, horizon) -> dict:
    """Validation L_P per horizon for the model, last value and the AR baseline (whose order
    is picked on these validation laps; its coefficients come from the training laps only)."""
    train_p = [e.power.astype(np.float64) for e in tr_eps]
    val_p = [e.power.astype(np.float64) for e in val_eps]
    order, coef = select_ar(train_p, val_p, horizon)
    out = {"linear_ar": {"order": order, "coef": coef.tolist()}}
    if val_eps:
        lv = np.concatenate([horizon_errors(p, predict_last_value(p, horizon)) for p in val_p])
        out["val_L_P"] = {
            "wjepa": episode_errors(model, val_eps).mean(0).tolist(),
            "last_value": lv.mean(0).tolist(),
            "linear_ar": np.concatenate([horizon_errors(p, predict_linear_ar(p, coef)) for p in val_p])
            .mean(0)
            .tolist(),
        }
    return out
