"""Episode replay for C-JEPA: aligned per-observation arrays and sequence sampling.

For an episode with observations o_0..o_T the aligned arrays (index t = 0..T) are:
``obs`` (T+1, 64, 64, 3) uint8, ``prev_action`` a_{t-1} (-1 at t = 0), ``reward``
r_{t-1} (0 at t = 0), ``terminal`` (o_t is terminal), ``first`` (t == 0) and
``expert`` (teacher's action at o_t, -1 where unknown or t = T).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rfwm.infra.errors import InputError


def align_episode(rec: dict) -> dict[str, np.ndarray]:
    obs = np.asarray(rec["obs"], dtype=np.uint8)
    t = obs.shape[0] - 1
    action = np.asarray(rec["action"])
    if action.ndim != 1:
        raise InputError(f"C-JEPA needs discrete actions (T,), got shape {action.shape}")
    if action.shape[0] != t:
        raise InputError(f"episode has {t + 1} observations but {action.shape[0]} actions")
    prev = np.concatenate([[-1], action]).astype(np.int64)
    reward = np.concatenate([[0.0], np.asarray(rec["reward"], dtype=np.float32)]).astype(np.float32)
    terminal = np.concatenate([[False], np.asarray(rec["terminated"], dtype=bool)])
    first = np.zeros(t + 1, dtype=bool)
    first[0] = True
    expert = np.full(t + 1, -1, dtype=np.int64)
    if "expert_action" in rec:
        expert[:t] = np.asarray(rec["expert_action"], dtype=np.int64)
    return {"obs": obs, "prev_action": prev, "reward": reward, "terminal": terminal, "first": first, "expert": expert}


def load_episode_file(path: str | Path) -> dict[str, np.ndarray]:
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            rec = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise InputError(f"{p}: not a readable episode file ({exc})") from None
    missing = {"obs", "action", "reward", "terminated"} - set(rec)
    if missing:
        raise InputError(f"{p}: episode file lacks {', '.join(sorted(missing))}")
    try:
        return align_episode(rec)
    except InputError as exc:
        raise InputError(f"{p}: {exc}") from None


class Replay:
    """In-memory episodes (uint8 images), sampled as (T, B) sequences."""

    def __init__(self, capacity_steps: int = 1_000_000):
        self.episodes: list[dict[str, np.ndarray]] = []
        self.sources: list[str] = []
        self.capacity = capacity_steps

    @property
    def steps(self) -> int:
        return sum(len(e["obs"]) for e in self.episodes)

    def add(self, ep: dict[str, np.ndarray], source: str = "") -> None:
        self.episodes.append(ep)
        self.sources.append(source)
        while self.steps > self.capacity and len(self.episodes) > 1:
            self.episodes.pop(0)
            self.sources.pop(0)

    def add_dir(self, directory: str | Path) -> int:
        d = Path(directory)
        files = sorted(d.glob("episode_*.npz"))
        if not files:
            raise InputError(f"{d}: no episode_*.npz files (write them with `rfwm collect`)")
        for f in files:
            self.add(load_episode_file(f), str(f))
        return len(files)

    def sample(self, rng: np.random.Generator, batch: int, length: int) -> dict[str, np.ndarray]:
        """Sequences (length, batch, ...) from episodes at least ``length`` long (weighted by length)."""
        ok = [i for i, e in enumerate(self.episodes) if len(e["obs"]) >= length]
        if not ok:
            raise InputError(f"no episode has {length} observations; collect longer episodes or use a shorter --seq")
        w = np.array([len(self.episodes[i]["obs"]) - length + 1 for i in ok], dtype=np.float64)
        picks = rng.choice(len(ok), size=batch, p=w / w.sum())
        out = {k: [] for k in self.episodes[0]}
        for j in picks:
            ep = self.episodes[ok[j]]
            s = int(rng.integers(0, len(ep["obs"]) - length + 1))
            for k in out:
                out[k].append(ep[k][s : s + length])
        res = {k: np.stack(v, axis=1) for k, v in out.items()}
        res["first"][0] = True  # a sequence starts with a fresh state
        return res
