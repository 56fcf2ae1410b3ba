"""Representations of a CSI file: the spectrogram and the persistence image of every
sliding window, and a synthetic CSI series to try them on.

Example::

    example_csi_file(ExampleCSISpec(steps=600, seed=1), Path("csi.npz"))
    spectrogram_file(SpectrogramSpec(window_length=128, segment_length=64), Path("csi.npz"), Path("spec.npy"))
    persistence_image_file(PersistenceImageSpec(homology=(0, 1)), Path("csi.npz"), Path("pi.npy"))
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.capture import CsiCapture
from rfwm.experiments.capture import CsiInputSpec
from rfwm.experiments.common import argument_default, check_output_path, seed_param, write_sidecar
from rfwm.experiments.spec import Spec, param
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError
from rfwm.infra.io import check_finite, check_memory, save_npy, save_npz
from rfwm.representations import persistence_images, sliding_spectrograms, windowed_diagrams
from rfwm.synthetic import example_csi

SERIES = ("gain-db", "gain-db-ap", "amplitude", "raw")
REDUCE = {"none": None, "ap": 1, "all": 0}  # --reduce -> sliding_spectrograms' keep_leading
_BAR_MIN_WINDOWS = 200  # fewer windows: no progress bar is worth showing


@dataclass(frozen=True)
class ExampleCSISpec(Spec):
    """A synthetic multipath CSI series of ``steps`` control steps at ``speed`` m/s."""

    steps: int = param(
        argument_default(example_csi, "n_steps"), f"Control steps ({CONTROL_STEP_S * 1e3:g} ms each).", minimum=1
    )
    speed: float = param(argument_default(example_csi, "speed"), "Receiver speed in m/s.")
    seed: int = seed_param()

    def validate(self) -> "ExampleCSISpec":
        super().validate()
        if not self.speed > 0:
            raise InputError(f"--speed must be > 0, got {self.speed}")
        return self


@dataclass(frozen=True)
class SpectrogramSpec(CsiInputSpec):
    """Spectrogram (STFT power, segments of ``segment_length`` every ``hop`` samples, taper
    ``window``) of every window of ``window_length`` samples, ``stride`` apart."""

    window_length: int = param(128, "Samples per window G_t (tau).", minimum=1)
    segment_length: int = param(64, "STFT segment length L.")
    hop: int | None = param(argument_default(sliding_spectrograms, "hop"), "Samples between segments; none: L//2.")
    stride: int = param(
        argument_default(sliding_spectrograms, "stride"), "Samples between consecutive windows.", minimum=1
    )
    window: str = param(argument_default(sliding_spectrograms, "window"), "scipy window name.")
    reduce: str = param(
        "all",
        "Average power over channels: none (keep all), ap (per AP site = first channel axis), all.",
        choices=tuple(REDUCE),
    )

    def validate(self) -> "SpectrogramSpec":
        super().validate()
        if self.segment_length > self.window_length:
            raise InputError(
                f"--segment-length {self.segment_length} must not exceed --window-length {self.window_length}"
            )
        return self


@dataclass(frozen=True)
class PersistenceImageSpec(CsiInputSpec):
    """Persistence images of the delay embedding (``dim``, ``delay``) of every window of
    ``window_length`` samples, ``stride`` apart, on one ``pixels`` x ``pixels`` grid."""

    window_length: int = param(128, "Samples per window (tau).", minimum=1)
    dim: int = param(10, "Delay-embedding dimension m.", minimum=1)
    delay: int = param(argument_default(windowed_diagrams, "delay"), "Delay-embedding lag in samples.", minimum=1)
    stride: int = param(
        argument_default(windowed_diagrams, "stride"), "Samples between consecutive windows.", minimum=1
    )
    pixels: int = param(20, "Image side in pixels (pixels x pixels).", minimum=1)
    sigma: float | None = param(None, "Gaussian variance (persim's sigma); none: pixel_size^2.")
    homology: tuple[int, ...] = param(
        argument_default(persistence_images, "homology"), "Homology dimensions, e.g. 0,1 (one image each)."
    )
    series: str = param(
        "gain-db",
        "Series embedded: total gain in dB, per-AP gain in dB, mean amplitude, or the raw real array.",
        choices=SERIES,
    )

    def validate(self) -> "PersistenceImageSpec":
        super().validate()
        if not self.homology or any(h not in (0, 1) for h in self.homology):
            raise InputError(f"--homology dimensions must be 0 or 1, got {','.join(map(str, self.homology))!r}")
        if self.window_length - (self.dim - 1) * self.delay < 2:
            raise InputError(
                f"--window-length {self.window_length} is too short for --dim {self.dim} "
                f"--delay {self.delay} (needs >= {(self.dim - 1) * self.delay + 2})"
            )
        if self.sigma is not None and not self.sigma > 0:
            raise InputError(f"--sigma must be > 0, got {self.sigma}")
        return self


# ------------------------------------------------------------------ input


def load_csi(path: Path, spec: CsiInputSpec | None = None) -> CsiCapture:
    """The CSI capture in ``path`` read as ``spec`` says (format, key, resampling; default
    ``auto``): (T, M, K) complex64 from a capture tool's log, the (T, ...) array of a
    .npy/.npz/.mat/HDF5 file. See :func:`rfwm.capture.load_csi`."""
    cap = (spec or CsiInputSpec()).read(path)
    if cap.csi.ndim < 1:
        raise InputError(f"{path}: expected a (T, ...) time series, got a scalar")
    peak = float(np.max(np.abs(cap.csi))) if cap.csi.size else 0.0
    if peak > MAX_CSI_MAGNITUDE:
        raise InputError(
            f"{path}: expected CSI magnitudes <= {MAX_CSI_MAGNITUDE:.0e} (their powers must fit in float64), "
            f"got values up to {peak:.3g}"
        )
    return cap


#: the largest |CSI| a representation accepts: powers and squared distances of larger values
#: overflow float64 (~1.8e308) over a window's sums
MAX_CSI_MAGNITUDE = 1e150


def input_record(cap: CsiCapture) -> tuple[dict, dict]:
    """(sidecar parameters, results) describing how the input was read and sampled; the
    results carry a ``note`` when the samples are not uniform in time."""
    s = cap.sampling()
    params = dict(input_format=cap.format, resampled=bool(cap.info.get("resampled_from")))
    results = dict(input_shape=list(cap.csi.shape), sample_rate_hz=s.rate_hz, uniform_sampling=s.uniform)
    if not s.uniform:
        results["note"] = f"{cap.source}: {s.describe()}; windows assume uniform sampling (--resample)"
    return params, results


def n_windows(n_time: int, window_length: int, stride: int, path: Path) -> int:
    """Sliding windows of ``window_length`` samples ``stride`` apart in ``n_time`` samples."""
    if window_length < 1 or stride < 1:
        raise InputError(f"--window-length and --stride must be >= 1, got {window_length}, {stride}")
    if n_time < window_length:
        raise InputError(
            f"{path}: {n_time} samples on axis 0, fewer than one window of --window-length {window_length}"
        )
    return (n_time - window_length) // stride + 1


def csi_series(x: np.ndarray, kind: str, path: Path) -> np.ndarray:
    """The real series that is delay-embedded: (T,) or (T, n_sites). ``kind``: ``gain-db``
    (10 log10 of the mean |g|^2 over every antenna and subcarrier), ``gain-db-ap`` (the
    same per AP site, the first channel axis), ``amplitude`` (sqrt of the mean |g|^2) or
    ``raw`` (a real (T,) or (T, C) array as it is)."""
    if kind == "raw":
        if np.iscomplexobj(x) or x.ndim not in (1, 2):
            raise InputError(f"{path}: --series raw needs a real (T,) or (T, C) array, got {x.dtype} {x.shape}")
        return x.astype(np.float64)
    if x.ndim < 2:
        raise InputError(
            f"{path}: --series {kind} needs CSI of shape (T, ...), got shape {x.shape}; "
            "use --series raw for a scalar series"
        )
    power = np.abs(x.astype(np.complex128)) ** 2
    if kind == "gain-db-ap":
        per = power.reshape(power.shape[0], power.shape[1], -1).mean(axis=2)
    else:
        per = power.reshape(power.shape[0], -1).mean(axis=1)
    if kind == "amplitude":
        return np.sqrt(per)
    if np.any(per <= 0):
        raise InputError(f"{path}: channel gain is zero at some step, so it has no dB value; use --series amplitude")
    return 10.0 * np.log10(per)


# ------------------------------------------------------------------ example CSI


def example_csi_file(spec: ExampleCSISpec, output: Path) -> dict:
    """Write the synthetic CSI series (:func:`rfwm.synthetic.example_csi`) to ``output``
    (.npz: csi (T, 3, 8, 16) complex64, positions (T, 2), dt) and its sidecar. Returns ``shape``."""
    check_output_path(output, (".npz",))
    spec.validate()
    check_memory(spec.steps * 3 * 8 * 16 * 8 * 4, "CSI series", "--steps")
    csi, pos = example_csi(n_steps=spec.steps, speed=spec.speed, seed=spec.seed)
    check_finite(csi, "CSI series", f"--speed {spec.speed:g}")
    save_npz(output, csi=csi, positions=pos, dt=CONTROL_STEP_S)
    results = dict(shape=list(csi.shape))
    write_sidecar(
        output, "example-csi", dict(steps=spec.steps, speed=spec.speed, seed=spec.seed, dt=CONTROL_STEP_S), results
    )
    return results


# ------------------------------------------------------------------ spectrogram


def spectrogram_file(
    spec: SpectrogramSpec,
    input: Path,
    output: Path,
    *,
    plot: Path | None = None,
    progress: Callable[[int], None] | None = None,
    on_windows: Callable[[int], None] | None = None,
) -> dict:
    """The spectrogram of every sliding window of the CSI in ``input`` (a (T, ...) real or
    complex array) to ``output`` (.npy, (n_windows, [channels,] n_freq, n_segments)), its
    sidecar (parameters, timing) and ``plot`` (.png of the first and last window).
    ``on_windows(n)`` is called once with the number of windows, ``progress(n)`` as n more
    are done. Returns ``shape``, ``n_windows``, ``seconds``, ``first_call_seconds`` (the
    warm-up: kernels loaded on a few windows) and ``ms_per_window`` (after it)."""
    check_output_path(output, (".npy",))
    spec.validate()
    cap = load_csi(input, spec)
    x = cap.csi
    if x.ndim == 1 and spec.reduce == "ap":
        raise InputError(f"{input}: --reduce ap needs a (T, sites, ...) array, got shape {x.shape}")
    n_win = n_windows(x.shape[0], spec.window_length, spec.stride, input)
    hop = spec.hop if spec.hop is not None else max(spec.segment_length // 2, 1)
    size = n_win * max(x[0].size, 1) * spec.segment_length * (spec.window_length // max(hop, 1) + 1) * 8
    check_memory(size, "spectrograms", "--window-length/--segment-length/--stride")
    if on_windows is not None:
        on_windows(n_win)
    out, warmup, elapsed = _sliding_spectrograms(spec, x, n_win, progress)
    check_finite(out, "spectrogram", str(input))
    save_npy(output, out)
    params = dict(
        input=str(input),
        window_length=spec.window_length,
        segment_length=spec.segment_length,
        hop=spec.hop if spec.hop is not None else max(spec.segment_length // 2, 1),
        stride=spec.stride,
        window=spec.window,
        reduce=spec.reduce,
        onesided=bool(np.isrealobj(x)),
    )
    read_params, read_results = input_record(cap)
    params.update(read_params)
    results = dict(
        shape=list(out.shape),
        n_windows=n_win,
        seconds=elapsed + warmup,
        first_call_seconds=warmup,
        ms_per_window=1e3 * elapsed / n_win,
    )
    results.update(read_results)
    write_sidecar(output, "spectrogram", params, results)
    if plot is not None:
        two_sided = np.iscomplexobj(x)
        shown = np.fft.fftshift(out, axes=-2) if two_sided else out  # two-sided: centre 0 Hz
        plot_first_last(
            shown,
            plot,
            "spectrogram",
            "segment",
            "frequency bin (0 Hz centred)" if two_sided else "frequency bin",
            log=True,
        )
    return results


def _sliding_spectrograms(spec: SpectrogramSpec, x: np.ndarray, n_win: int, progress):
    """(spectrograms, warm-up seconds, seconds after it) of the (T, ...) array ``x``."""
    tau, L, stride, keep = spec.window_length, spec.segment_length, spec.stride, REDUCE[spec.reduce]
    # (..., T) with time contiguous: each window is then whole rows, which the spectrogram
    # reads without a strided gather (0.14 instead of 0.18 ms per (3, 8, 16) window)
    series = np.ascontiguousarray(np.moveaxis(x, 0, -1))
    t_warm = time.perf_counter()
    # validates L/hop and loads the compiled kernels (FFT, window gather) on a few windows
    sliding_spectrograms(
        series[..., : tau + (min(n_win, 64) - 1) * stride], tau, L, spec.hop, stride, spec.window, keep_leading=keep
    )
    t0 = time.perf_counter()
    out = sliding_spectrograms(
        series, tau, L, spec.hop, stride, spec.window, keep_leading=keep, progress=_increments(progress)
    )
    return out, t0 - t_warm, time.perf_counter() - t0


def _increments(progress: Callable[[int], None] | None) -> Callable[[int], None] | None:
    """A callback taking a running total that passes ``progress`` the increments."""
    if progress is None:
        return None
    last = 0

    def update(done: int) -> None:
        nonlocal last
        progress(done - last)
        last = done

    return update


def shows_progress(n_windows: int) -> bool:
    """Whether a run over ``n_windows`` windows is long enough for a progress bar."""
    return n_windows >= _BAR_MIN_WINDOWS


# ------------------------------------------------------------------ persistence image


def persistence_image_file(spec: PersistenceImageSpec, input: Path, output: Path, *, plot: Path | None = None) -> dict:
    """Persistence images of every sliding window of the series of the CSI in ``input``
    (``spec.series``, see :func:`csi_series`): each window delay-embedded in R^dim, its
    Vietoris-Rips H0/H1 diagrams rasterised on one square grid fitted to all windows
    (infinite bars dropped). Writes ``output`` (.npy, (n_windows, [sites,] n_homology, P, P)),
    its sidecar (ranges, pixel size, sigma, timing) and ``plot`` (.png of the first and last
    window). Returns ``shape``, ``n_windows``, ``seconds``, ``diagram_seconds``,
    ``first_call_seconds`` (the first window alone) and ``ms_per_window`` (after it)."""
    check_output_path(output, (".npy",))
    spec.validate()
    cap = load_csi(input, spec)
    series = csi_series(cap.csi, spec.series, input)
    n_win = n_windows(series.shape[0], spec.window_length, spec.stride, input)
    size = n_win * max(series[0].size, 1) * len(spec.homology) * spec.pixels**2 * 8 * 2
    check_memory(size, "persistence images", "--pixels/--window-length/--stride")
    out, grid, timing = _persistence_images(spec, series)
    check_finite(out, "persistence image", str(input))
    save_npy(output, out)
    params = dict(
        input=str(input),
        window_length=spec.window_length,
        dim=spec.dim,
        delay=spec.delay,
        stride=spec.stride,
        pixels=spec.pixels,
        sigma=grid["sigma"],
        homology=list(spec.homology),
        series=spec.series,
        birth_range=list(grid["birth_range"]),
        pers_range=list(grid["pers_range"]),
        pixel_size=grid["pixel_size"],
        infinite="drop",
    )
    read_params, read_results = input_record(cap)
    params.update(read_params)
    elapsed, warmup = timing["seconds"], timing["first_call_seconds"]
    results = dict(
        shape=list(out.shape),
        n_windows=n_win,
        seconds=elapsed + warmup,
        diagram_seconds=timing["diagram_seconds"],
        first_call_seconds=warmup,
        ms_per_window=1e3 * elapsed / n_win,
    )
    results.update(read_results)
    write_sidecar(output, "persistence-image", params, results)
    if plot is not None:
        plot_first_last(out, plot, "persistence image", "persistence", "birth", log=False, pi=True)
    return results


def _persistence_images(spec: PersistenceImageSpec, series: np.ndarray) -> tuple[np.ndarray, dict, dict]:
    """(images, grid: birth_range/pers_range/pixel_size/sigma, timing) of the real series."""
    from rfwm.representations.sliding_persistence import fit_image_ranges, images_from_diagrams

    tau, hom, maxdim = spec.window_length, spec.homology, max(spec.homology)
    t_warm = time.perf_counter()  # the first window alone: loads the compiled kernels
    first = windowed_diagrams(series[:tau], tau, spec.dim, spec.delay, 1, maxdim=maxdim)
    images_from_diagrams(first, hom, *fit_image_ranges(first, hom, spec.pixels))
    t0 = time.perf_counter()
    wd = windowed_diagrams(series, tau, spec.dim, spec.delay, spec.stride, maxdim=maxdim)
    t_dgm = time.perf_counter() - t0
    birth_range, pers_range, pixel = fit_image_ranges(wd, hom, spec.pixels)
    var = pixel**2 if spec.sigma is None else spec.sigma
    if not (var > 0):
        raise InputError(f"--sigma must be > 0, got {var}")
    out = images_from_diagrams(wd, hom, birth_range, pers_range, pixel, sigma=var)
    timing = {"seconds": time.perf_counter() - t0, "first_call_seconds": t0 - t_warm, "diagram_seconds": t_dgm}
    return out, {"birth_range": birth_range, "pers_range": pers_range, "pixel_size": pixel, "sigma": var}, timing


# ------------------------------------------------------------------ plot


def plot_first_last(
    out: np.ndarray, path: Path, title: str, xlabel: str, ylabel: str, log: bool, pi: bool = False
) -> None:
    """PNG of the first and last image of ``out`` (n, ..., a, b), any channel/homology axes
    averaged; ``log`` in dB; ``pi``: persistence images (persistence on the vertical axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure

    first, last = out[0], out[-1]
    while first.ndim > 2:  # average any channel / homology axes for the picture
        first, last = first.mean(axis=0), last.mean(axis=0)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    for ax, img, name in zip(axes, (first, last), ("first window", "last window")):
        data = 10 * np.log10(np.maximum(img, 1e-30)) if log else img
        shown = data.T if pi else data  # persistence images: persistence on the vertical axis
        im = ax.imshow(shown, origin="lower", aspect="auto", cmap="magma")
        ax.set_title(f"{title}: {name}")
        ax.set_xlabel(ylabel + " pixel" if pi else xlabel)
        ax.set_ylabel(xlabel + " pixel" if pi else ylabel)
        fig.colorbar(im, ax=ax, label="dB" if log else "intensity")
    save_figure(fig, path)
    plt.close(fig)
