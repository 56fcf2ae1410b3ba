"""Wireless observations q_t for W-JEPA, from a CSI history (Sec. III-B of the paper).

Input is the CSI time series of an episode, ``csi`` (T, S, M, K) complex (S AP sites,
M antennas, K subcarriers), one sample per 35 ms control step. Three representations:

* ``csi`` -- raw g_t: per site the unit-norm CSI (real and imaginary parts) and the site's
  wideband gain in dB, flattened: (2*S*M*K + S,).
* ``spectrogram`` -- q^s_t: the spectrogram of the window G_t = [g_{t-tau+1} .. g_t] of
  every antenna/subcarrier series (complex, so two-sided Doppler spectra, 0 Hz centred),
  averaged over antennas and subcarriers per site, in dB: (S, L, n_segments), plus the site
  gains at t in dB (S,) as a side vector (the last segment averages L samples, so the
  image alone blurs the current level).
* ``pi`` -- q^p_t: per site the persistence images (H0 and H1) of the delay embedding
  (dimension m, lag d) of the window's wideband gain in dB: (S, 2, P, P), plus the site
  gains at t in dB (S,) as a side vector. Rips persistence is invariant to translating the
  series, so the image alone cannot tell a strong channel from a weak one; the side
  vector restores the level that the power target depends on.

Windows before the episode's first tau samples are completed by repeating the first
sample (edge padding), exactly as :class:`OnlineRepresentation` does at a reset, so batch
(training) and per-step (closed-loop) representations are identical.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

import numpy as np

from rfwm.infra.errors import InputError
from rfwm.representations import StreamingPersistenceImages, StreamingSpectrogram, spectrogram
from rfwm.representations.sliding_persistence import fit_image_ranges, images_from_diagrams, windowed_diagrams

REPRESENTATIONS = ("csi", "spectrogram", "pi")
FEATURE_VERSION = 2  # bump when the arrays episode_features returns change (cache keys)
GAIN_FLOOR = 1e-13  # power floor before dB conversions (-130 dB; exact zeros occur in
# the Doppler bins of constant, edge-padded windows)


@dataclass(frozen=True)
class ReprConfig:
    """Which representation and its generation parameters (samples are 35 ms steps)."""

    kind: str = "csi"
    window_length: int = 64  # tau (2.24 s of history)
    segment_length: int = 16  # L (spectrogram)
    hop: int = 8  # spectrogram hop
    dim: int = 5  # m (persistence)
    delay: int = 1  # embedding lag (persistence)
    pixels: int = 12  # P x P persistence images
    # persistence-image grid, fitted on the training windows (filled in by fit_pi_grid)
    birth_range: tuple = field(default=(0.0, 1.0))
    pers_range: tuple = field(default=(0.0, 1.0))
    pixel_size: float = 1.0 / 12

    def validate(self) -> "ReprConfig":
        if self.kind not in REPRESENTATIONS:
            raise InputError(f"representation must be one of {', '.join(REPRESENTATIONS)}, got {self.kind!r}")
        for name in ("window_length", "segment_length", "hop", "dim", "delay", "pixels"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InputError(f"{name} must be a positive integer, got {v!r}")
        if self.kind == "spectrogram":
            if self.segment_length > self.window_length:
                raise InputError(
                    f"segment length L={self.segment_length} exceeds the window length tau={self.window_length}"
                )
            if self.hop > self.segment_length:
                raise InputError(f"hop {self.hop} exceeds the segment length L={self.segment_length}")
        if self.kind == "pi" and self.window_length - (self.dim - 1) * self.delay < 2:
            raise InputError(
                f"window length tau={self.window_length} is too short for m={self.dim}, lag {self.delay} "
                f"(needs >= {(self.dim - 1) * self.delay + 2})"
            )
        return self

    def to_dict(self) -> dict:
        d = asdict(self)
        d["birth_range"], d["pers_range"] = list(self.birth_range), list(self.pers_range)
        return d

    @staticmethod
    def from_dict(d: dict) -> "ReprConfig":
        d = dict(d)
        d["birth_range"], d["pers_range"] = tuple(d["birth_range"]), tuple(d["pers_range"])
        return ReprConfig(**d).validate()

    def key(self) -> str:
        """Hash of the parameters that change the representation (for caches)."""
        d = {"kind": self.kind, "version": FEATURE_VERSION}
        if self.kind == "spectrogram":
            d.update(window_length=self.window_length, segment_length=self.segment_length, hop=self.hop)
        elif self.kind == "pi":
            d.update(
                window_length=self.window_length,
                dim=self.dim,
                delay=self.delay,
                pixels=self.pixels,
                birth_range=list(self.birth_range),
                pers_range=list(self.pers_range),
                pixel_size=self.pixel_size,
            )
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def n_segments(self) -> int:
        return (self.window_length - self.segment_length) // self.hop + 1


def check_csi(csi, where: str = "csi") -> np.ndarray:
    """A finite complex (T, S, M, K) CSI series with T >= 1."""
    x = np.asarray(csi)
    if x.ndim != 4 or not np.iscomplexobj(x):
        raise InputError(
            f"{where}: expected complex CSI of shape (T, sites, antennas, subcarriers), got {x.dtype} {x.shape}"
        )
    if x.shape[0] < 1:
        raise InputError(f"{where}: CSI series is empty")
    if not np.all(np.isfinite(x)):
        raise InputError(f"{where}: CSI contains NaN/Inf")
    return x


def site_gain_db(csi: np.ndarray) -> np.ndarray:
    """Wideband channel gain per site: (..., S, M, K) -> (..., S) float64, 10 log10 mean |g|^2."""
    p = np.mean(np.abs(csi.astype(np.complex128)) ** 2, axis=(-1, -2))
    return 10.0 * np.log10(np.maximum(p, GAIN_FLOOR))


def raw_csi_features(csi: np.ndarray) -> np.ndarray:
    """g_t features: (T, S, M, K) -> (T, 2*S*M*K + S) float32 (see module docstring)."""
    x = csi.astype(np.complex128)
    norm = np.sqrt(np.maximum(np.sum(np.abs(x) ** 2, axis=(-1, -2), keepdims=True), GAIN_FLOOR))
    u = x / norm
    T = x.shape[0]
    return np.concatenate([u.real.reshape(T, -1), u.imag.reshape(T, -1), site_gain_db(x)], axis=1).astype(np.float32)


def _edge_pad(x: np.ndarray, n: int) -> np.ndarray:
    return np.concatenate([np.repeat(x[:1], n, axis=0), x], axis=0) if n > 0 else x


def _spectrogram_db(power_ap: np.ndarray) -> np.ndarray:
    """Per-site mean power (..., L, n) -> dB with 0 Hz centred on the frequency axis."""
    return (10.0 * np.log10(np.maximum(np.fft.fftshift(power_ap, axes=-2), GAIN_FLOOR))).astype(np.float32)


def spectrogram_features(csi: np.ndarray, cfg: ReprConfig) -> np.ndarray:
    """q^s_t for every step: (T, S, M, K) -> (T, S, L, n_segments) float32 dB."""
    T, S = csi.shape[:2]
    tau, L, hop = cfg.window_length, cfg.segment_length, cfg.hop
    x = _edge_pad(csi.astype(np.complex64), tau - 1)  # (T+tau-1, S, M, K)
    series = np.moveaxis(x.reshape(x.shape[0], S, -1), 0, -1)  # (S, MK, T+tau-1)
    # every segment start once (hop 1); window t uses starts t + j*hop (padded index)
    seg = np.stack(
        [spectrogram(np.ascontiguousarray(series[s]), L, hop=1).mean(axis=0) for s in range(S)]
    )  # (S, L, T+tau-L)
    starts = np.arange(T)[:, None] + hop * np.arange(cfg.n_segments())[None, :]
    out = np.moveaxis(seg[:, :, starts], 2, 0)  # (T, S, L, n_seg)
    return np.ascontiguousarray(_spectrogram_db(out))


def pi_diagrams(csi: np.ndarray, cfg: ReprConfig):
    """H0/H1 diagrams of every window of every site's gain series (windowed_diagrams)."""
    gains = _edge_pad(site_gain_db(csi), cfg.window_length - 1)  # (T+tau-1, S)
    return windowed_diagrams(gains, cfg.window_length, cfg.dim, cfg.delay, 1, maxdim=1)


def fit_pi_grid(csi_list: list[np.ndarray], cfg: ReprConfig) -> ReprConfig:
    """The persistence-image grid covering every finite H0/H1 point of the given episodes."""
    lo, hi, width = np.inf, -np.inf, 0.0
    for csi in csi_list:
        br, pr, _ = fit_image_ranges(pi_diagrams(csi, cfg), (0, 1), cfg.pixels)
        lo, hi, width = min(lo, br[0]), max(hi, br[1]), max(width, pr[1])
    width = max(width, hi - lo)
    mid = 0.5 * (lo + hi)
    pixel = width / cfg.pixels
    span = pixel * (cfg.pixels + 1e-6)
    return ReprConfig(
        **{
            **cfg.to_dict(),
            "birth_range": (mid - span / 2, mid + span / 2),
            "pers_range": (0.0, span),
            "pixel_size": pixel,
        }
    )


def pi_features(csi: np.ndarray, cfg: ReprConfig) -> tuple[np.ndarray, np.ndarray]:
    """q^p_t for every step: images (T, S, 2, P, P) float32 and side gains (T, S) float32 dB."""
    wd = pi_diagrams(csi, cfg)
    imgs = images_from_diagrams(wd, (0, 1), cfg.birth_range, cfg.pers_range, cfg.pixel_size, sigma=cfg.pixel_size**2)
    return imgs.astype(np.float32), site_gain_db(csi).astype(np.float32)


def episode_features(csi: np.ndarray, cfg: ReprConfig) -> dict[str, np.ndarray]:
    """All q_t of an episode as arrays with a leading time axis: ``{"x": ..., "side": ...}``
    (``side`` only for ``pi``)."""
    csi = check_csi(csi)
    if cfg.kind == "csi":
        return {"x": raw_csi_features(csi)}
    if cfg.kind == "spectrogram":
        return {"x": spectrogram_features(csi, cfg), "side": site_gain_db(csi).astype(np.float32)}
    imgs, side = pi_features(csi, cfg)
    return {"x": imgs, "side": side}


def feature_keys(cfg: ReprConfig) -> tuple[str, ...]:
    return ("x",) if cfg.kind == "csi" else ("x", "side")


def feature_shapes(cfg: ReprConfig, csi_shape: tuple[int, int, int]) -> tuple[tuple, tuple]:
    """(input shape, side shape) of one q_t for a CSI sample of shape (S, M, K)."""
    S, M, K = csi_shape
    if cfg.kind == "csi":
        return (2 * S * M * K + S,), ()
    if cfg.kind == "spectrogram":
        return (S, cfg.segment_length, cfg.n_segments()), (S,)
    return (S * 2, cfg.pixels, cfg.pixels), (S,)


class OnlineRepresentation:
    """q_t one control step at a time (the closed loop): ``push(g_t)`` -> features of this step.

    The spectrogram uses :class:`rfwm.StreamingSpectrogram` (a sliding DFT per channel per
    step); the persistence image uses :class:`rfwm.StreamingPersistenceImages` (the
    newest window of every site's gain series, diagrams and images in one numba call).
    Output equals :func:`episode_features` row by row (same edge padding; the spectrogram
    to the sliding DFT's rounding, ~1e-13 relative before the float32 cast).
    """

    def __init__(self, cfg: ReprConfig, csi_shape: tuple[int, int, int]):
        self.cfg = cfg.validate()
        self.csi_shape = tuple(int(v) for v in csi_shape)
        self._stream = self._pi = None
        if cfg.kind == "pi":
            self._pi = StreamingPersistenceImages(
                self.csi_shape[0],
                cfg.window_length,
                cfg.dim,
                cfg.delay,
                homology=(0, 1),
                birth_range=cfg.birth_range,
                pers_range=cfg.pers_range,
                pixel_size=cfg.pixel_size,
                sigma=cfg.pixel_size**2,
            )
        if cfg.kind == "spectrogram":
            self._stream = StreamingSpectrogram(
                (self.csi_shape[0], self.csi_shape[1] * self.csi_shape[2]),
                cfg.window_length,
                cfg.segment_length,
                cfg.hop,
                complex_input=True,
                dtype=np.complex64,
            )
        self.reset()

    def reset(self) -> None:
        self.n_pushed = 0
        for stream in (self._stream, self._pi):
            if stream is not None:
                stream.reset()

    def push(self, g: np.ndarray) -> dict[str, np.ndarray]:
        g = np.asarray(g)
        if g.shape != self.csi_shape or not np.iscomplexobj(g):
            raise InputError(f"CSI sample must be complex of shape {self.csi_shape}, got {g.dtype} {g.shape}")
        if not np.all(np.isfinite(g)):
            raise InputError("CSI sample contains NaN/Inf")
        cfg = self.cfg
        first = self.n_pushed == 0
        self.n_pushed += 1
        if cfg.kind == "csi":
            return {"x": raw_csi_features(g[None])[0]}
        if cfg.kind == "spectrogram":
            flat = g.reshape(self.csi_shape[0], -1).astype(np.complex64)
            reps = cfg.window_length if first else 1
            for _ in range(reps):
                spec = self._stream.push(flat)
            return {"x": _spectrogram_db(spec.mean(axis=1)), "side": site_gain_db(g[None])[0].astype(np.float32)}
        gain = site_gain_db(g[None])[0]  # (S,)
        img = self._pi.push(gain)  # (S, 2, P, P)
        return {"x": img.astype(np.float32), "side": gain.astype(np.float32)}
