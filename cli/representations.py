"""``rfwm spectrogram`` and ``rfwm persistence-image``: representations of a CSI file."""
from __future__ import annotations

import time
from pathlib import Path

import click
import numpy as np
from tqdm import tqdm

import rfwm
from rfwm.infra.errors import InputError
from rfwm.infra.io import load_array, save_figure, save_npy

from rfwm.cli.common import check_output_path, parse_int_list, seed_option, user_errors, write_sidecar

SERIES = ("gain-db", "gain-db-ap", "amplitude", "raw")


def _load_csi(path: Path) -> np.ndarray:
    x = load_array(path, default_keys=("csi", "series"))
    if x.ndim < 1:
        raise InputError(f"{path}: expected a (T, ...) time series, got a scalar")
    return x


def _n_windows(n_time: int, window_length: int, stride: int, path: Path) -> int:
    if window_length < 1 or stride < 1:
        raise InputError(f"--window-length and --stride must be >= 1, got {window_length}, {stride}")
    if n_time < window_length:
        raise InputError(f"{path}: {n_time} samples on axis 0, fewer than one window of --window-length {window_length}")
    return (n_time - window_length) // stride + 1


@click.command("spectrogram")
@click.argument("csi", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output .npy of spectrogram images.")
@click.option("--window-length", "tau", type=int, default=128, show_default=True, help="Samples per window G_t (tau).")
@click.option("--segment-length", "L", type=int, default=64, show_default=True, help="STFT segment length L.")
@click.option("--hop", type=int, default=None, help="Samples between segments [default: L//2].")
@click.option("--stride", type=int, default=1, show_default=True, help="Samples between consecutive windows.")
@click.option("--window", "taper", default="hann", show_default=True, help="scipy window name.")
@click.option("--reduce", "reduce_", type=click.Choice(["none", "ap", "all"]), default="all", show_default=True,
              help="Average power over channels: none (keep all), ap (per AP site = first channel axis), all.")
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG of the first and last window.")
@seed_option
@user_errors
def spectrogram_cmd(csi, output, tau, L, hop, stride, taper, reduce_, plot, seed):
    """Spectrogram image of every sliding window of a CSI time series.

    CSI is a (T, ...) real or complex array in .npy/.npz (e.g. (T, 3, 8, 16) = AP site x
    antenna x subcarrier, as written by `rfwm example-csi` or `rfwm channel`). Output shape:
    (n_windows, [channels,] n_freq, n_segments); parameters and timing go to OUTPUT.json.

    \b
    Examples:
      rfwm spectrogram csi.npz -o spec.npy --window-length 128 --segment-length 64 --plot spec.png
      rfwm spectrogram csi.npy -o spec_ap.npy --reduce ap --stride 4
    """
    check_output_path(output, (".npy",))
    x = _load_csi(csi)
    if L > tau:
        raise InputError(f"--segment-length {L} must not exceed --window-length {tau}")
    if x.ndim == 1 and reduce_ == "ap":
        raise InputError(f"{csi}: --reduce ap needs a (T, sites, ...) array, got shape {x.shape}")
    n_win = _n_windows(x.shape[0], tau, stride, csi)
    # (..., T) with time contiguous: each window is then whole rows, which the spectrogram
    # reads without a strided gather (0.14 instead of 0.18 ms per (3, 8, 16) window)
    series = np.ascontiguousarray(np.moveaxis(x, 0, -1))
    keep = {"none": None, "ap": 1, "all": 0}[reduce_]
    t_warm = time.perf_counter()
    # validates L/hop and loads the compiled kernels (FFT, window gather) on a few windows
    rfwm.sliding_spectrograms(series[..., :tau + (min(n_win, 64) - 1) * stride], tau, L, hop, stride, taper,
                              keep_leading=keep)
    t0 = time.perf_counter()
    warmup = t0 - t_warm
    with tqdm(total=n_win, desc="spectrogram", unit="win", disable=n_win < 200, leave=False) as bar:
        out = rfwm.sliding_spectrograms(series, tau, L, hop, stride, taper, keep_leading=keep,
                                        progress=lambda done: bar.update(done - bar.n))
    elapsed = time.perf_counter() - t0
    save_npy(output, out)
    params = dict(input=str(csi), window_length=tau, segment_length=L, hop=hop if hop is not None else max(L // 2, 1),
                  stride=stride, window=taper, reduce=reduce_, seed=seed, onesided=bool(np.isrealobj(x)))
    per_window = 1e3 * elapsed / n_win
    write_sidecar(output, "spectrogram", params, dict(shape=list(out.shape), n_windows=n_win, seconds=elapsed + warmup,
                                                      first_call_seconds=warmup, ms_per_window=per_window))
    if plot is not None:
        shown = out if np.isrealobj(x) else np.fft.fftshift(out, axes=-2)  # two-sided: centre 0 Hz
        _plot_images(shown, plot, "spectrogram", "segment", "frequency bin (0 Hz centred)" if np.iscomplexobj(x) else "frequency bin", log=True)
    click.echo(f"wrote {output} {tuple(out.shape)} ({per_window:.3f} ms/window after a first call of {warmup:.2f} s)")


def csi_series(x: np.ndarray, kind: str, path: Path) -> np.ndarray:
    """The real series that is delay-embedded: (T,) or (T, n_sites)."""
    if kind == "raw":
        if np.iscomplexobj(x) or x.ndim not in (1, 2):
            raise InputError(f"{path}: --series raw needs a real (T,) or (T, C) array, got {x.dtype} {x.shape}")
        return x.astype(np.float64)
    if x.ndim < 2:
        raise InputError(f"{path}: --series {kind} needs CSI of shape (T, ...), got shape {x.shape}; use --series raw for a scalar series")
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


@click.command("persistence-image")
@click.argument("csi", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output .npy of persistence images.")
@click.option("--window-length", "tau", type=int, default=128, show_default=True, help="Samples per window (tau).")
@click.option("--dim", type=int, default=10, show_default=True, help="Delay-embedding dimension m.")
@click.option("--delay", type=int, default=1, show_default=True, help="Delay-embedding lag in samples.")
@click.option("--stride", type=int, default=1, show_default=True, help="Samples between consecutive windows.")
@click.option("--pixels", type=int, default=20, show_default=True, help="Image side in pixels (pixels x pixels).")
@click.option("--sigma", type=float, default=None, help="Gaussian variance (persim's sigma) [default: pixel_size^2].")
@click.option("--homology", default="1", show_default=True, help="Homology dimensions, e.g. 0,1 (one image each).")
@click.option("--series", "series_kind", type=click.Choice(SERIES), default="gain-db", show_default=True,
              help="Series embedded: total gain in dB, per-AP gain in dB, mean amplitude, or the raw real array.")
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG of the first and last window.")
@seed_option
@user_errors
def persistence_image_cmd(csi, output, tau, dim, delay, stride, pixels, sigma, homology, series_kind, plot, seed):
    """Persistence image of every sliding window of a CSI time series.

    The series (default: total channel gain in dB, 10*log10 of the mean |g|^2 over all
    antennas and subcarriers) of each window is delay-embedded in R^m, its Vietoris-Rips
    H0/H1 diagrams are computed, and each is rasterised on one square grid fitted to all
    windows (so images are comparable). Output: (n_windows, [sites,] n_homology, P, P);
    ranges, pixel size, sigma and timing go to OUTPUT.json. Infinite bars are dropped.

    \b
    Examples:
      rfwm persistence-image csi.npz -o pi.npy --window-length 128 --dim 10 --plot pi.png
      rfwm persistence-image csi.npz -o pi_ap.npy --series gain-db-ap --homology 0,1 --stride 8
    """
    check_output_path(output, (".npy",))
    hom = parse_int_list(homology, "homology")
    if any(h not in (0, 1) for h in hom):
        raise InputError(f"--homology dimensions must be 0 or 1, got {homology!r}")
    if dim < 1 or delay < 1 or pixels < 1:
        raise InputError(f"--dim, --delay and --pixels must be >= 1, got {dim}, {delay}, {pixels}")
    if tau - (dim - 1) * delay < 2:
        raise InputError(f"--window-length {tau} is too short for --dim {dim} --delay {delay} (needs >= {(dim - 1) * delay + 2})")
    x = _load_csi(csi)
    series = csi_series(x, series_kind, csi)
    n_win = _n_windows(series.shape[0], tau, stride, csi)
    from rfwm.representations.sliding_persistence import images_from_diagrams

    t_warm = time.perf_counter()        # the first window alone: loads the compiled kernels
    first = rfwm.windowed_diagrams(series[:tau], tau, dim, delay, 1, maxdim=max(hom))
    images_from_diagrams(first, hom, *rfwm.fit_image_ranges(first, hom, pixels))
    t0 = time.perf_counter()
    warmup = t0 - t_warm
    wd = rfwm.windowed_diagrams(series, tau, dim, delay, stride, maxdim=max(hom))
    t_dgm = time.perf_counter() - t0
    birth_range, pers_range, pixel = rfwm.fit_image_ranges(wd, hom, pixels)
    var = pixel ** 2 if sigma is None else sigma
    if not (var > 0):
        raise InputError(f"--sigma must be > 0, got {sigma}")
    out = images_from_diagrams(wd, hom, birth_range, pers_range, pixel, sigma=var)
    elapsed = time.perf_counter() - t0
    per_window = 1e3 * elapsed / n_win
    save_npy(output, out)
    params = dict(input=str(csi), window_length=tau, dim=dim, delay=delay, stride=stride, pixels=pixels,
                  sigma=var, homology=list(hom), series=series_kind, seed=seed, birth_range=list(birth_range),
                  pers_range=list(pers_range), pixel_size=pixel, infinite="drop")
    write_sidecar(output, "persistence-image", params, dict(shape=list(out.shape), n_windows=n_win,
                                                            seconds=elapsed + warmup, diagram_seconds=t_dgm,
                                                            first_call_seconds=warmup,
                                                            ms_per_window=per_window))
    if plot is not None:
        _plot_images(out, plot, "persistence image", "persistence", "birth", log=False, pi=True)
    click.echo(f"wrote {output} {tuple(out.shape)} ({per_window:.3f} ms/window after a first call of {warmup:.2f} s)")


def _plot_images(out: np.ndarray, path: Path, title: str, xlabel: str, ylabel: str, log: bool, pi: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
