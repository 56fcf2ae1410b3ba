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
from rfwm.infra.errors import InputError
from rfwm.infra.io import save_json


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


def spec_option(spec_cls, name: str, *decls: str, **click_kwargs):
    """A ``click.option`` for field ``name`` of ``spec_cls``: its default and help text come
    from the spec (:func:`rfwm.experiments.spec.param`), so the CLI never restates a default.
    ``decls`` default to ``--<name-with-dashes>``; the parameter keeps the field's name, and
    the option records ``spec_field = (spec_cls, name)`` for the defaults test.

    Example::

        @spec_option(ClosedLoopSpec, "laps")
        @spec_option(ClosedLoopSpec, "kind", "--repr")
    """
    import types
    import typing

    default = spec_cls.field_default(name)
    field = spec_cls._field(name)
    flag = field.metadata.get("flag")
    decls = decls or ((flag,) if flag else ("--" + name.replace("_", "-"),))
    click_kwargs.setdefault("help", spec_cls.field_help(name))
    choices = field.metadata.get("choices")
    hint = typing.get_type_hints(spec_cls)[name]
    if "type" not in click_kwargs and not click_kwargs.get("is_flag"):
        if choices is not None:
            click_kwargs["type"] = click.Choice(tuple(str(c) for c in choices))
        else:
            kind = hint
            if typing.get_origin(hint) in (typing.Union, types.UnionType):
                kind = next(a for a in typing.get_args(hint) if a is not type(None))
            if kind is Path:
                click_kwargs["type"] = click.Path(path_type=Path)
            elif kind in (int, float, str, bool):
                click_kwargs["type"] = kind
            elif typing.get_origin(kind) is tuple:
                click_kwargs["type"] = str          # comma-separated; the spec parses it
    if isinstance(default, tuple):
        shown = ",".join(map(str, default))
        click_kwargs.setdefault("show_default", shown)
        default = shown
    else:
        click_kwargs.setdefault("show_default", default is not None)
    if hint is bool and "/" not in "".join(decls) and not click_kwargs.get("is_flag"):
        click_kwargs["is_flag"] = True
        click_kwargs.pop("type", None)

    def decorate(fn):
        fn = click.option(*decls, name, default=default, **click_kwargs)(fn)
        fn.__click_params__[-1].spec_field = (spec_cls, name)
        return fn

    return decorate


def spec_from_options(spec_cls, options: dict):
    """The validated spec from a command's keyword arguments (those named like its fields)."""
    names = set(spec_cls.field_names())
    return spec_cls.from_dict({k: v for k, v in options.items() if k in names}).validate()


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


def check_collect_config(output: Path, config: dict) -> None:
    """Refuse an episode directory whose ``collect.json`` records another config."""
    cfg_path = output / "collect.json"
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text()).get("params", {})
        if {k: old.get(k) for k in config} != config:
            raise InputError(f"{output}: holds episodes collected with another config ({cfg_path}); "
                             "use a new output directory")


def collect_episodes(output: Path, episodes: int, seed: int, run, summarize) -> None:
    """Episodes i = 0..N-1 into OUTPUT/episode_NNNN.npz and OUTPUT/index.json (both written
    atomically), keeping those already there (a re-run resumes). ``run(i)`` returns the
    episode record, ``summarize(record)`` its index row; prints one line per episode."""
    from rfwm.infra.io import save_npz
    index_path = output / "index.json"
    index = json.loads(index_path.read_text()) if index_path.exists() else {}
    t0 = time.perf_counter()
    total_steps = 0
    for i in range(episodes):
        path = output / f"episode_{i:04d}.npz"
        if path.exists() and str(i) in index:
            continue
        rec = run(i)
        save_npz(path, **rec)
        index[str(i)] = summarize(rec) | {"file": path.name, "seed": seed + i}
        save_json(index_path, index)
        total_steps += int(rec["steps"])
        row = index[str(i)]
        click.echo(f"episode {i}: {row['steps']} steps, reward {row['total_reward']:.1f}, "
                   f"lap {100 * row['lap_completion']:.0f}%, {row['termination']}")
    elapsed = time.perf_counter() - t0
    rate = f", {total_steps / elapsed:.0f} steps/s" if total_steps else ""
    click.echo(f"wrote {len(index)} episode(s) to {output}{rate}")


def write_history_csv(rows: list[dict], path: Path) -> None:
    """Training curves as CSV (one row per log interval, columns from the first row), atomically."""
    from rfwm.infra.io import atomic_path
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
