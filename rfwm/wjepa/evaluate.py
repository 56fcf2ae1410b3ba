"""Held-out evaluation of trained W-JEPA models and the baselines, and per-step timing."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from rfwm.wjepa.baselines import horizon_errors, predict_last_value, predict_linear_ar
from rfwm.wjepa.dataset import EpisodeData, load_episode
from rfwm.wjepa.features import OnlineRepresentation
from rfwm.wjepa.model_io import LoadedWJEPA, predict_step
from rfwm.wjepa.trainer import episode_errors, predict_episode


def model_episodes(loaded: LoadedWJEPA, pairs: list[tuple[Path, Path]], use_cache: bool = True) -> list[EpisodeData]:
    return [load_episode(ep, lat, loaded.repr_cfg, loaded.horizon, use_cache) for ep, lat in pairs]


def summarize(errors: np.ndarray) -> dict:
    """(N, H) absolute errors -> L_P (mean) and its std per horizon, W."""
    return {"L_P": errors.mean(0).tolist(), "L_P_std": errors.std(0).tolist(), "n": int(errors.shape[0])}


def wjepa_errors(loaded: LoadedWJEPA, episodes: list[EpisodeData]) -> np.ndarray:
    return episode_errors(loaded.model, episodes)


def baseline_errors(powers: list[np.ndarray], horizon: int, ar_coef: np.ndarray) -> dict[str, np.ndarray]:
    return {
        "last_value": np.concatenate([horizon_errors(p, predict_last_value(p, horizon)) for p in powers]),
        "linear_ar": np.concatenate([horizon_errors(p, predict_linear_ar(p, ar_coef)) for p in powers]),
    }


def generation_time_ms(loaded: LoadedWJEPA, csi: np.ndarray, steps: int = 200) -> float:
    """Median per-step cost of updating the representation online (T_G), ms, one thread."""
    rep = OnlineRepresentation(loaded.repr_cfg, csi.shape[1:])
    rep.push(csi[0])
    times = []
    for g in csi[1 : steps + 1]:
        t0 = time.perf_counter()
        rep.push(g)
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def step_time_ms(
    loaded: LoadedWJEPA, csi: np.ndarray, h_imag: np.ndarray, z_imag: np.ndarray, steps: int = 200
) -> float:
    """Median per-step cost of representation update + encoder + H-step prediction, ms."""
    rep = OnlineRepresentation(loaded.repr_cfg, csi.shape[1:])
    rep.push(csi[0])
    H = loaded.horizon
    times = []
    for t in range(1, min(steps + 1, csi.shape[0])):
        t0 = time.perf_counter()
        q = rep.push(csi[t])
        predict_step(loaded.model, q, h_imag[t, :H], z_imag[t, :H])
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def power_traces(loaded: LoadedWJEPA, episode: EpisodeData) -> np.ndarray:
    """p_hat_{t+k|t} (T+1, H) of one episode, for plots."""
    return predict_episode(loaded.model, episode)
