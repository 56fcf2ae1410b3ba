"""Shared CLI plumbing: one-line errors with exit status 2, configs beside outputs, plotting."""
from __future__ import annotations

import functools
import json
import platform
import sys
import time
from pathlib import Path

import click
import numpy as np

from rfwm import __version__
from rfwm.errors import InputError
from rfwm.io import save_json


def user_errors(fn):
    """Turn library input errors into ``error: <one line>`` on stderr and exit status 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except InputError as exc:
            click.echo(f"error: {str(exc).splitlines()[0]}", err=True)
            sys.exit(2)

    return wrapper


def seed_option(fn):
    return click.option("--seed", type=int, default=0, show_default=True,
                        help="Random seed (recorded in the config written beside the output).")(fn)


def sidecar_path(output: Path) -> Path:
    """``spec.npy`` -> ``spec.json``: where the resolved config and timing go."""
    return output.with_suffix(".json")


def write_sidecar(output: Path, command: str, params: dict, results: dict) -> None:
    save_json(sidecar_path(output), {
        "command": command,
        "rfwm_version": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "created_unix": time.time(),
        "params": params,
        "results": results,
    })


def write_history_csv(rows: list[dict], path: Path) -> None:
    """Training curves as CSV (one row per log interval, columns from the first row), atomically."""
    from rfwm.io import atomic_path
    keys = list(rows[0].keys())
    with atomic_path(path) as tmp:
        tmp.write_text(",".join(keys) + "\n" + "\n".join(",".join(f"{h[k]:.6g}" for k in keys) for h in rows) + "\n")


def check_output_path(output: Path, suffixes: tuple[str, ...]) -> None:
    if output.suffix not in suffixes:
        raise InputError(f"{output}: output must end in {' or '.join(suffixes)}, got {output.suffix or 'no suffix'!r}")


def parse_int_list(text: str, name: str) -> tuple[int, ...]:
    return _parse_list(text, name, int, "integers")


def parse_float_list(text: str, name: str) -> tuple[float, ...]:
    return _parse_list(text, name, float, "numbers")


def _parse_list(text: str, name: str, kind, what: str) -> tuple:
    try:
        vals = tuple(kind(v) for v in text.split(",") if v.strip() != "")
    except ValueError:
        raise InputError(f"--{name} must be a comma-separated list of {what}, got {text!r}") from None
    if not vals:
        raise InputError(f"--{name} is empty")
    return vals


def dumps(obj) -> str:
    return json.dumps(obj, indent=2, default=str)
