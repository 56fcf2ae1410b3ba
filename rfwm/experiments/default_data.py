"""The default E1 training data set: laps of the exploring PID controller on the nominal
scenario and their latents under the shipped C-JEPA, collected on first use and cached.

What ``rfwm train-wjepa`` trains on when it is given no ``--data``. The set lives under
``$RFWM_CACHE_DIR/datasets/e1-<key>/`` (``~/.cache/rfwm`` by default), ``key`` the SHA-256
of its settings (scenario, controller, laps, step limit, reset seed, the C-JEPA's bytes,
the imagination horizon), so a change of any of them collects a new set and laps already
collected are reused after an interruption.

Example::

    data, latents = default_dataset(episodes=16, horizon=5)
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Callable

from rfwm.experiments.cjepa import EPISODE_MAX_STEPS

SCENARIO = "E1"
CONTROLLER = "pid-eps"
RESET_SEED = 100  # laps use reset seeds 100, 101, ...: apart from the evaluation's held-out seeds


def dataset_settings(episodes: int, horizon: int, max_steps: int = EPISODE_MAX_STEPS) -> dict:
    """What identifies a default data set (the C-JEPA by its bytes)."""
    from rfwm.infra.io import file_sha256
    from rfwm.infra.model_registry import shipped_model

    return {
        "scenario": SCENARIO,
        "controller": CONTROLLER,
        "episodes": int(episodes),
        "max_steps": int(max_steps),
        "seed": RESET_SEED,
        "cjepa_sha256": file_sha256(shipped_model("cjepa_e1")),
        "horizon": int(horizon),
    }


def dataset_dir(settings: dict) -> Path:
    """``$RFWM_CACHE_DIR/datasets/e1-<16 hex digits of the settings' SHA-256>``."""
    from rfwm.infra.io import cache_root

    key = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]
    return cache_root() / "datasets" / f"{SCENARIO.lower()}-{key}"


def default_dataset(
    episodes: int,
    horizon: int,
    *,
    max_steps: int = EPISODE_MAX_STEPS,
    progress: Callable[[int], None] | None = None,
    atlas_progress: Callable[[int, int], None] | None = None,
    on_status: Callable[[str], None] | None = None,
) -> tuple[Path, Path]:
    """(episode directory, latents directory) of the default data set, collecting what is
    missing. ``progress(1)`` per environment step collected (at most ``episodes * max_steps``);
    ``on_status(text)`` says where the set is and whether it is being collected."""
    from rfwm.experiments.wjepa import collect_heldout
    from rfwm.infra.model_registry import shipped_model

    settings = dataset_settings(episodes, horizon, max_steps)
    root = dataset_dir(settings)
    data, lat = root / "heldout" / "episodes", root / "heldout" / "latents"
    done = all((d / f"episode_{i:04d}.npz").exists() for d in (data, lat) for i in range(episodes))
    if on_status is not None:
        what = "cached" if done else f"collecting {episodes} {SCENARIO} {CONTROLLER} laps (first use)"
        on_status(f"default data set: {what} in {root}")
    if not done:
        collect_heldout(
            root,
            SCENARIO,
            CONTROLLER,
            episodes,
            max_steps,
            None,
            RESET_SEED,
            shipped_model("cjepa_e1"),
            horizon,
            progress=progress,
            atlas_progress=atlas_progress,
        )
    return data, lat
