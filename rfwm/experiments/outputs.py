"""Where a command writes when it is not told (its default output), and the rule that an
existing output is kept unless the run is told to replace it (``--force``).

Defaults go beside the input (a representation of ``csi.npy`` is ``csi.spectrogram.npy``)
or into the working directory (``runs/E4/pid_s0/``, ``wjepa_csi.pt``), never into the
installed package.

Example::

    out = representation_output(Path("csi.npy"), "spectrogram")     # csi.spectrogram.npy
    refuse_existing(out, force=False)     # InputError if csi.spectrogram.npy exists
"""

from __future__ import annotations

from pathlib import Path

from rfwm.infra.errors import InputError

RUNS_DIR = Path("runs")


def representation_output(input: Path, kind: str) -> Path:
    """``<stem>.<kind>.npy`` beside ``input``: ``data/csi.npz`` -> ``data/csi.spectrogram.npy``."""
    input = Path(input)
    return input.with_name(f"{input.stem}.{kind}.npy")


def channel_output(scenario: str, scene: Path | None = None) -> Path:
    """``csi_<scenario>.npz`` (``csi_e1.npz``) in the working directory; with a user scene
    file ``csi_<scene stem>_<scenario>.npz``."""
    tag = scenario.strip().lower() if scene is None else f"{Path(scene).stem}_{scenario.strip().lower()}"
    return Path(f"csi_{tag}.npz")


def collect_output(scenario: str, controller: str, scene: Path | None = None) -> Path:
    """``data/<scenario>_<controller>`` (``data/e1_pid-eps``) in the working directory; with a
    user scene file ``data/<scene stem>_<scenario>_<controller>``."""
    tag = scenario.strip().lower() if scene is None else f"{Path(scene).stem}_{scenario.strip().lower()}"
    return Path("data") / f"{tag}_{controller}"


def closed_loop_output(
    scenario: str, controller: str, seed: int, scene: Path | None = None, schedule: str | None = None
) -> Path:
    """``runs/<scenario>/<controller>_s<seed>`` in the working directory; with a user scene
    file ``runs/<scene stem>-<scenario>/...`` so runs on different scenes never share a folder;
    with another uplink ``schedule`` than the controller's own (e.g. ``periodic3``)
    ``<controller>-<schedule>_s<seed>``."""
    folder = scenario if scene is None else f"{Path(scene).stem}-{scenario}"
    name = controller if not schedule else f"{controller}-{schedule}"
    return RUNS_DIR / folder / f"{name}_s{seed}"


def model_output(output: Path | None, default: str, force: bool, resume: bool = False) -> Path:
    """``output``, or ``default`` in the working directory; an existing checkpoint (or its
    sidecar) is refused unless ``force``, or ``resume`` (which continues from it)."""
    output = Path(default) if output is None else Path(output)
    if not resume:
        refuse_existing(output, force, output.with_suffix(".json"))
    return output


def refuse_existing(output: Path | None, force: bool, *also: Path | None) -> None:
    """Raise :class:`InputError` when ``output`` (a file, or a non-empty folder) or any of
    ``also`` (its sidecars, plots) already exists and ``force`` is not set; ``None`` entries
    are outputs not asked for."""
    if force:
        return
    for path in (Path(p) for p in (output, *also) if p is not None):
        if path.is_dir() and any(path.iterdir()) or path.is_file():
            raise InputError(f"{path}: already exists; pass --force to overwrite it or choose another -o")
