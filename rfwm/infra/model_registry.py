"""The shipped trained models, resolved by name.

The models are package data of ``rfwm.models`` (found with :mod:`importlib.resources`,
so they are found from a wheel as from a checkout). ``RFWM_MODELS_DIR`` points the
registry at another directory holding files of the same names.

Example::

    from rfwm.infra.model_registry import shipped_model
    path = shipped_model("cjepa_e1")            # .../rfwm/models/cjepa_e1.pt
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from rfwm.infra.errors import InputError

MODELS_ENV = "RFWM_MODELS_DIR"

#: name -> file of every shipped model
SHIPPED = {
    "cjepa_e1": "cjepa_e1.pt",
    "cjepa_carracing": "cjepa_carracing.pt",
    "wjepa_csi": "wjepa_csi.pt",
    "wjepa_spectrogram": "wjepa_spectrogram.pt",
    "wjepa_pi": "wjepa_pi.pt",
    "wjepa_csi_unconditioned": "wjepa_csi_unconditioned.pt",
    "wjepa_spectrogram_unconditioned": "wjepa_spectrogram_unconditioned.pt",
    "wjepa_pi_unconditioned": "wjepa_pi_unconditioned.pt",
    "dqn_e1": "dqn_e1.pt",
    "vit_e1": "vit_e1.pt",
    "vae_e1": "vae_e1.pt",
    "detector_e1": "detector_e1.json",
}


def models_dir() -> Path:
    """The directory the shipped models are read from: ``$RFWM_MODELS_DIR`` if set, else the
    installed ``rfwm.models`` package."""
    override = os.environ.get(MODELS_ENV)
    if override:
        path = Path(override)
        if not path.is_dir():
            raise InputError(
                f"{MODELS_ENV}={override}: expected a directory of models, got "
                f"{'a file' if path.exists() else 'no such path'}"
            )
        return path
    return Path(str(resources.files("rfwm.models")))


def shipped_model(name: str) -> Path:
    """Path of the shipped model ``name`` (a key of :data:`SHIPPED`); an
    :class:`~rfwm.infra.errors.InputError` names the directory when the file is missing."""
    try:
        file = SHIPPED[name]
    except KeyError:
        raise InputError(f"unknown shipped model {name!r}; known: {', '.join(sorted(SHIPPED))}") from None
    path = models_dir() / file
    if not path.is_file():
        raise InputError(
            f"{path}: shipped model {name!r} not found in {path.parent} "
            f"(set {MODELS_ENV} to a directory that holds {file})"
        )
    return path
