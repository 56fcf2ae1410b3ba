"""What run functions share: the JSON sidecar beside an output, output-suffix checks, training
curves as CSV, the seed field, and defaults read from the library functions a spec field feeds.

Example::

    check_output_path(Path("spec.npy"), (".npy",))
    write_sidecar(Path("spec.npy"), "spectrogram", {"stride": 1}, {"n_windows": 10})   # -> spec.json
"""

from __future__ import annotations

import inspect
import platform
import time
from pathlib import Path

import numpy as np

from rfwm import __version__
from rfwm.experiments.spec import param
from rfwm.infra.errors import InputError
from rfwm.infra.io import save_json

DEFAULT_SEED = 0
SEED_HELP = "Random seed (recorded in the config written beside the output)."


def seed_param():
    """The ``seed`` field every experiment spec carries."""
    return param(DEFAULT_SEED, SEED_HELP)


def argument_default(fn, name: str):
    """The default of parameter ``name`` of ``fn`` (a function or a class's ``__init__``), so a
    spec field can take its default from the library function it is passed to.

    Example: ``argument_default(sliding_spectrograms, "stride")`` -> ``1``."""
    target = fn.__init__ if inspect.isclass(fn) else fn
    default = inspect.signature(target).parameters[name].default
    if default is inspect.Parameter.empty:
        raise TypeError(f"{fn.__qualname__}() has no default for {name!r}")
    return default


def sidecar_path(output: Path) -> Path:
    """``spec.npy`` -> ``spec.json``: where the resolved config and timing go."""
    return Path(output).with_suffix(".json")


def write_sidecar(output: Path, command: str, params: dict, results: dict) -> None:
    """``OUTPUT.json`` (atomically): command, versions, creation time, ``params`` and ``results``."""
    save_json(
        sidecar_path(output),
        {
            "command": command,
            "rfwm_version": __version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "created_unix": time.time(),
            "params": params,
            "results": results,
        },
    )


def check_output_path(output: Path | None, suffixes: tuple[str, ...]) -> None:
    """Refuse an output whose suffix is not one of ``suffixes`` (``None``: nothing to check)."""
    if output is not None and Path(output).suffix not in suffixes:
        output = Path(output)
        raise InputError(f"{output}: output must end in {' or '.join(suffixes)}, got {output.suffix or 'no suffix'!r}")


def write_history_csv(rows: list[dict], path: Path) -> None:
    """Training curves as CSV (one row per log interval, columns from the first row), atomically."""
    from rfwm.infra.io import atomic_path

    keys = list(rows[0].keys())
    with atomic_path(path) as tmp:
        tmp.write_text(",".join(keys) + "\n" + "\n".join(",".join(f"{h[k]:.6g}" for k in keys) for h in rows) + "\n")
