"""W-JEPA training data: per-episode representations (cached), target powers and the
imagined C-JEPA latents, and minibatches of (t, t+1, .., t+H) windows."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.infra.errors import InputError
from rfwm.infra.io import cache_root, save_npz
from rfwm.wjepa.features import ReprConfig, check_csi, episode_features, feature_keys


@dataclass
class EpisodeData:
    """One episode: q_t as ``x`` (T+1, ...) [and ``side`` (T+1, S)], ``power`` p_t (T+1,) W,
    imagined latents ``h`` (T+1, H, D) float16 and ``z`` (T+1, H, groups) uint8."""

    name: str
    x: np.ndarray
    side: np.ndarray | None
    power: np.ndarray
    h: np.ndarray
    z: np.ndarray

    @property
    def n_starts(self) -> int:
        """Start steps t with p_{t..t+H} and q_{t..t+H} inside the episode."""
        return max(self.x.shape[0] - self.h.shape[1], 0)


def repr_cache_dir() -> Path:
    return cache_root() / "repr"


def cached_features(csi: np.ndarray, cfg: ReprConfig, use_cache: bool = True) -> dict[str, np.ndarray]:
    """:func:`episode_features`, cached under ``$RFWM_CACHE_DIR/repr/`` by a hash of the CSI
    bytes and the representation parameters (written atomically; a corrupt entry is rebuilt)."""
    csi = check_csi(csi)
    key = hashlib.sha256(np.ascontiguousarray(csi).tobytes() + str(csi.shape).encode()).hexdigest()[:20]
    path = repr_cache_dir() / f"{cfg.kind}_{cfg.key()}_{key}.npz"
    if use_cache and path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                feats = {k: z[k] for k in z.files}
            if set(feats) == set(feature_keys(cfg)) and all(v.shape[0] == csi.shape[0] for v in feats.values()):
                return feats
        except Exception:  # corrupt or truncated cache entry: rebuild it
            pass
    feats = episode_features(csi, cfg)
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_npz(path, compressed=False, **feats)
    return feats


def _load_npz(path: Path, keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise InputError(f"{path}: missing array(s) {', '.join(missing)} (found {', '.join(z.files)})")
            return {k: z[k] for k in keys}
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: not a readable .npz file ({type(exc).__name__})") from None


def episode_files(data_dir: Path, latents_dir: Path) -> list[tuple[Path, Path]]:
    """Matching (episode, latents) file pairs; every episode needs its latents file."""
    files = sorted(Path(data_dir).glob("episode_*.npz"))
    if not files:
        raise InputError(f"{data_dir}: no episode_*.npz files")
    pairs = []
    for f in files:
        lat = Path(latents_dir) / f.name
        if not lat.exists():
            raise InputError(f"{lat}: missing latents for {f} (run: rfwm latents --data {data_dir} -o {latents_dir})")
        pairs.append((f, lat))
    return pairs


def load_episode_csi(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(csi (T+1, S, M, K) complex, target power (T+1,) W) of an episode file."""
    d = _load_npz(path, ("csi", "target_power"))
    csi, p = d["csi"], d["target_power"]
    check_csi(csi, str(path))
    if p.shape != (csi.shape[0],) or not np.all(np.isfinite(p)):
        raise InputError(f"{path}: target_power must be finite of shape ({csi.shape[0]},), got {p.shape}")
    return csi, p


def load_episode(episode: Path, latents: Path, cfg: ReprConfig, horizon: int, use_cache: bool = True) -> EpisodeData:
    csi, power = load_episode_csi(episode)
    lat = _load_npz(latents, ("h_imag", "z_imag"))
    h, z = lat["h_imag"], lat["z_imag"]
    if h.ndim != 3 or h.shape[0] != csi.shape[0] or z.shape[:2] != h.shape[:2]:
        raise InputError(
            f"{latents}: h_imag/z_imag must be (T+1, H, ...) with T+1 = {csi.shape[0]} "
            f"(episode {episode.name}), got {h.shape} and {z.shape}"
        )
    if h.shape[1] < horizon:
        raise InputError(
            f"{latents}: imagination horizon {h.shape[1]} < H = {horizon}; rerun rfwm latents --horizon {horizon}"
        )
    feats = cached_features(csi, cfg, use_cache)
    return EpisodeData(
        episode.name, feats["x"], feats.get("side"), power.astype(np.float32), h[:, :horizon], z[:, :horizon]
    )


class WindowSampler:
    """Minibatches of start steps over a list of episodes (uniform over all valid starts)."""

    def __init__(self, episodes: list[EpisodeData], horizon: int):
        self.episodes, self.horizon = episodes, horizon
        self.index = (
            np.concatenate(
                [
                    np.stack([np.full(e.n_starts, i), np.arange(e.n_starts)], 1)
                    for i, e in enumerate(episodes)
                    if e.n_starts > 0
                ]
            )
            if episodes
            else np.empty((0, 2), int)
        )
        if self.index.shape[0] == 0:
            raise InputError(f"no episode is longer than the horizon H = {horizon}")

    def __len__(self) -> int:
        return self.index.shape[0]

    def batch(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """rows: indices into ``self.index`` -> x (B, H+1, ...), side (B, H+1, S) or None,
        power (B, H+1), h (B, H, D) float32, z (B, H, G)."""
        H = self.horizon
        xs, sides, ps, hs, zs = [], [], [], [], []
        for ep_i, t in self.index[rows]:
            e = self.episodes[ep_i]
            xs.append(e.x[t : t + H + 1])
            if e.side is not None:
                sides.append(e.side[t : t + H + 1])
            ps.append(e.power[t : t + H + 1])
            hs.append(e.h[t])
            zs.append(e.z[t])
        return {
            "x": np.stack(xs),
            "side": np.stack(sides) if sides else None,
            "power": np.stack(ps),
            "h": np.stack(hs).astype(np.float32),
            "z": np.stack(zs),
        }

    def epoch(self, rng: np.random.Generator, batch_size: int):
        order = rng.permutation(len(self))
        for i in range(0, len(order) - batch_size + 1, batch_size):
            yield self.batch(order[i : i + batch_size])
