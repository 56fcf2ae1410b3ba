"""``rfwm spectrogram`` and ``rfwm persistence-image``: representations of a CSI file;
``rfwm example-csi``: a synthetic CSI file to try them on."""

from __future__ import annotations

from pathlib import Path

import click

from rfwm.cli.common import claim_output, spec_from_options, spec_option, user_errors
from rfwm.experiments.representations import ExampleCSISpec, PersistenceImageSpec, SpectrogramSpec


def _output(csi: Path, output: Path | None, kind: str, force: bool, plot: Path | None) -> Path:
    """``output``, or ``<csi stem>.<kind>.npy`` beside CSI; refused if it (or its sidecar) exists without --force."""
    from rfwm.experiments.common import sidecar_path
    from rfwm.experiments.outputs import refuse_existing, representation_output

    output = representation_output(csi, kind) if output is None else output
    claim_output(output)
    refuse_existing(output, force, sidecar_path(output), *([plot] if plot is not None else []))
    return output


def _note(r: dict) -> None:
    """How the input was sampled, on stderr, when the windows' uniform spacing does not hold."""
    if r.get("note"):
        click.echo(f"note: {r['note']}", err=True)


def _summary(output: Path, r: dict) -> str:
    return (
        f"wrote {output} {tuple(r['shape'])} ({r['ms_per_window']:.3f} ms/window after a first call of "
        f"{r['first_call_seconds']:.2f} s)"
    )


@click.command("spectrogram")
@click.argument("csi", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Output .npy of spectrogram images; none: CSI's name with .spectrogram.npy, beside it.",
)
@spec_option(SpectrogramSpec, "format")
@spec_option(SpectrogramSpec, "key")
@spec_option(SpectrogramSpec, "resample")
@spec_option(SpectrogramSpec, "window_length")
@spec_option(SpectrogramSpec, "segment_length")
@spec_option(SpectrogramSpec, "hop")
@spec_option(SpectrogramSpec, "stride")
@spec_option(SpectrogramSpec, "window")
@spec_option(SpectrogramSpec, "reduce")
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG of the first and last window.")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@user_errors
def spectrogram_cmd(csi, output, plot, force, **options):
    """Spectrogram image of every sliding window of a CSI time series.

    CSI is a (T, ...) real or complex array in .npy/.npz/.mat/HDF5 (e.g. (T, 3, 8, 16) = AP
    site x antenna x subcarrier, as written by `rfwm example-csi` or `rfwm channel`), or a
    capture tool's log (Intel 5300, Atheros, Nexmon, ESP32, PicoScenes: (T, links, subcarriers)). Output shape:
    (n_windows, [channels,] n_freq, n_segments); parameters and timing go to OUTPUT.json.

    \b
    Examples:
      rfwm spectrogram csi.npz                  # -> csi.spectrogram.npy + csi.spectrogram.json
      rfwm spectrogram csi.npz -o spec.npy --window-length 128 --segment-length 64 --plot spec.png
      rfwm spectrogram csi.npy -o spec_ap.npy --reduce ap --stride 4
    """
    from tqdm import tqdm

    from rfwm.experiments.representations import shows_progress, spectrogram_file

    output = _output(csi, output, "spectrogram", force, plot)
    bar = None

    def windows(n: int) -> None:
        nonlocal bar
        bar = tqdm(total=n, desc="spectrogram", unit="win", disable=not shows_progress(n), leave=False)

    try:
        r = spectrogram_file(
            spec_from_options(SpectrogramSpec, options),
            csi,
            output,
            plot=plot,
            progress=lambda n: bar.update(n),
            on_windows=windows,
        )
    finally:
        if bar is not None:
            bar.close()
    _note(r)
    click.echo(_summary(output, r))


@click.command("persistence-image")
@click.argument("csi", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Output .npy of persistence images; none: CSI's name with .persistence-image.npy, beside it.",
)
@spec_option(PersistenceImageSpec, "format")
@spec_option(PersistenceImageSpec, "key")
@spec_option(PersistenceImageSpec, "resample")
@spec_option(PersistenceImageSpec, "window_length")
@spec_option(PersistenceImageSpec, "dim")
@spec_option(PersistenceImageSpec, "delay")
@spec_option(PersistenceImageSpec, "stride")
@spec_option(PersistenceImageSpec, "pixels")
@spec_option(PersistenceImageSpec, "sigma")
@spec_option(PersistenceImageSpec, "homology")
@spec_option(PersistenceImageSpec, "series")
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG of the first and last window.")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@user_errors
def persistence_image_cmd(csi, output, plot, force, **options):
    """Persistence image of every sliding window of a CSI time series.

    The series (default: total channel gain in dB, 10*log10 of the mean |g|^2 over all
    antennas and subcarriers) of each window is delay-embedded in R^m, its Vietoris-Rips
    H0/H1 diagrams are computed, and each is rasterised on one square grid fitted to all
    windows (so images are comparable). Output: (n_windows, [sites,] n_homology, P, P);
    ranges, pixel size, sigma and timing go to OUTPUT.json. Infinite bars are dropped.

    \b
    Examples:
      rfwm persistence-image csi.npz            # -> csi.persistence-image.npy + .json
      rfwm persistence-image csi.npz -o pi.npy --window-length 128 --dim 10 --plot pi.png
      rfwm persistence-image csi.npz -o pi_ap.npy --series gain-db-ap --homology 0,1 --stride 8
    """
    from rfwm.experiments.representations import persistence_image_file

    output = _output(csi, output, "persistence-image", force, plot)
    r = persistence_image_file(spec_from_options(PersistenceImageSpec, options), csi, output, plot=plot)
    _note(r)
    click.echo(_summary(output, r))


@click.command("example-csi")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Output .npz (csi, positions, dt); none: csi.npz.",
)
@spec_option(ExampleCSISpec, "steps")
@spec_option(ExampleCSISpec, "speed")
@spec_option(ExampleCSISpec, "seed")
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@user_errors
def example_csi_cmd(output, force, **options):
    """Write a synthetic multipath CSI series (T, 3, 8, 16) for trying the representations.

    A closed-form geometric model (line of sight plus point scatterers, 3 AP sites with 4x2
    arrays, 16 subcarriers over 20 MHz at 2.14 GHz) of a receiver driving a circle; the
    physics-based channel comes from Sionna RT instead.

    \b
    Example:
      rfwm example-csi -o csi.npz --steps 600 --seed 1
    """
    from rfwm.experiments.common import sidecar_path
    from rfwm.experiments.outputs import refuse_existing
    from rfwm.experiments.representations import example_csi_file

    output = Path("csi.npz") if output is None else output
    claim_output(output)
    refuse_existing(output, force, sidecar_path(output))
    r = example_csi_file(spec_from_options(ExampleCSISpec, options), output)
    click.echo(f"wrote {output} csi {tuple(r['shape'])}")
