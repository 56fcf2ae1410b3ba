"""The C-JEPA training loop: replay updates, periodic episodes with the current policy,
atomic checkpoints and resume. The environment is injected (``collect``), so this module
does not depend on the simulator."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.cjepa.replay import Replay, align_episode, load_episode_file
from rfwm.cjepa.trainer import Trainer, load_checkpoint
from rfwm.infra.checkpoints import checkpoint_errors, save_checkpoint


@dataclass
class LoopState:
    history: list[dict] = field(default_factory=list)  # averaged update metrics per log interval
    episodes: list[dict] = field(default_factory=list)  # summaries of the policy's own episodes
    online_files: list[str] = field(default_factory=list)  # episodes it added to replay (for resume)


def _mean(rows: list[dict]) -> dict:
    keys = rows[0].keys()
    return {k: float(np.nanmean([r[k] for r in rows])) for k in keys}


def run(
    trainer: Trainer,
    replay: Replay,
    rng: np.random.Generator,
    updates: int,
    *,
    checkpoint_path: Path,
    online_dir: Path,
    collect: Callable[[int], dict] | None = None,
    collect_every: int = 500,
    checkpoint_every: int = 250,
    log_every: int = 25,
    state: LoopState | None = None,
    progress: Callable[[int, dict], None] | None = None,
    seed: int = 0,
    stop: Callable[[LoopState], bool] | None = None,
) -> LoopState:
    """Train until ``trainer.updates == updates``. ``collect(episode_index)`` runs one episode
    with the current model and returns its record (saved to ``online_dir`` and replayed);
    ``stop(state)``, asked after each such episode, ends training early (checkpointed)."""
    from rfwm.infra.io import save_npz

    st = state or LoopState()
    window: list[dict] = []
    cfg = trainer.cfg
    while trainer.updates < updates:
        metrics = trainer.update(replay.sample(rng, cfg.batch, cfg.seq))
        window.append(metrics)
        u = trainer.updates
        if u % log_every == 0 or u == updates:
            st.history.append({"update": u} | _mean(window))
            window = []
        if collect is not None and collect_every > 0 and u % collect_every == 0:
            idx = len(st.online_files)
            rec = collect(idx)
            path = online_dir / f"episode_{idx:04d}.npz"
            save_npz(path, **rec)
            replay.add(align_episode(rec), str(path))
            st.online_files.append(str(path))
            st.episodes.append(
                {
                    "update": u,
                    "steps": int(rec["steps"]),
                    "total_reward": float(rec["total_reward"]),
                    "lap_completion": float(rec["lap_completion"]),
                    "termination": str(rec["termination"]),
                }
            )
        stopping = stop is not None and bool(st.episodes) and st.episodes[-1]["update"] == u and stop(st)
        if u % checkpoint_every == 0 or u == updates or stopping:
            save_checkpoint(
                checkpoint_path,
                trainer.state(
                    {
                        "history": st.history,
                        "episodes": st.episodes,
                        "online_files": st.online_files,
                        "numpy_rng": rng.bit_generator.state,
                        "seed": seed,
                    }
                ),
            )
        if progress is not None:
            progress(u, st.history[-1] if st.history else {})
        if stopping:
            break
    return st


def first_lap(episodes: list[dict], base_steps: int) -> dict | None:
    """Steps to the first completed lap: ``base_steps`` (the replayed data set's env steps)
    plus the policy's episodes up to and including the first with ``lap_completion >= 1``;
    None when no episode completed one."""
    steps = base_steps
    for e in episodes:
        steps += int(e["steps"])
        if e["lap_completion"] >= 1.0:
            return {"env_steps": steps, "update": int(e["update"]), "policy_episodes": episodes.index(e) + 1}
    return None


def resume(trainer: Trainer, replay: Replay, checkpoint_path: Path) -> tuple[LoopState, np.random.Generator]:
    """Restore trainer, loop state, numpy RNG and the online episodes from a checkpoint."""
    with checkpoint_errors(checkpoint_path, "rfwm-cjepa resume"):
        extra = trainer.load_state(load_checkpoint(checkpoint_path))
        rng = np.random.default_rng()
        rng.bit_generator.state = extra["numpy_rng"]
    st = LoopState(
        history=list(extra.get("history", [])),
        episodes=list(extra.get("episodes", [])),
        online_files=list(extra.get("online_files", [])),
    )
    for f in st.online_files:
        replay.add(load_episode_file(f), f)
    return st, rng
