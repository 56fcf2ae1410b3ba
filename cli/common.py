"""Shared CLI plumbing: one-line errors with exit status 2, options bound to spec fields,
progress bars, configs beside outputs."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import click

from rfwm.experiments.common import DEFAULT_SEED, SEED_HELP, check_output_path, sidecar_path, write_sidecar
from rfwm.infra.errors import InputError

__all__ = [
    "user_errors",
    "claim_output",
    "spec_option",
    "option_group",
    "spec_from_options",
    "seed_option",
    "LazyBar",
    "atlas_bar",
    "sidecar_path",
    "write_sidecar",
    "check_output_path",
    "check_collect_config",
    "collect_episodes",
    "echo_episode",
    "parse_int_list",
    "parse_float_list",
    "dumps",
]


def user_errors(fn):
    """The error boundary of a command (see :func:`rfwm.cli.errors.run_command`): its outputs
    checked before it runs and undone if it fails, bad input as ``error: <one line>`` with exit
    status 2, an interrupt as one line with exit status 130."""
    from rfwm.cli.errors import run_command

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        return run_command(fn, args, kwargs)

    return wrapper


def claim_output(path, directory: bool = False) -> Path:
    """Register an output the command resolved itself (a default path) with the running
    command's boundary: checked writable now, undone if the command fails. Returns ``path``.

    Example::

        output = claim_output(output or default_output(spec), directory=True)
    """
    from rfwm.cli.errors import claim

    return claim(path, directory)


def spec_option(spec_cls, name: str, *decls: str, **click_kwargs):
    """A ``click.option`` for field ``name`` of ``spec_cls``: its default and help text come
    from the spec (:func:`rfwm.experiments.spec.param`), so the CLI never restates a default.
    ``decls`` default to ``--<name-with-dashes>``; the parameter keeps the field's name, and
    the option records ``spec_field = (spec_cls, name)`` for the defaults test. A tuple field
    is typed comma-separated, or, with ``multiple=True``, as a repeated option.

    Example::

        @spec_option(ClosedLoopSpec, "laps")
        @spec_option(TrainDQNSpec, "data", multiple=True, required=True)    # --data A --data B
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
                item = typing.get_args(kind)[0]
                repeated = click_kwargs.get("multiple") and item in (Path, int, float, str)
                click_kwargs["type"] = (click.Path(path_type=Path) if item is Path else item) if repeated else str
    if isinstance(default, tuple) and click_kwargs.get("multiple"):
        click_kwargs.setdefault("show_default", bool(default))
    elif isinstance(default, tuple):
        default = ",".join(map(str, default))  # comma-separated, as typed; click shows it
        click_kwargs.setdefault("show_default", True)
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


def option_group(*decorators):
    """One decorator applying ``decorators`` in the order listed (the first is the first
    option of ``--help``): for option sets that several commands share.

    Example::

        engine_options = option_group(spec_option(SweepSpec, "engine"), spec_option(SweepSpec, "workers"))
    """

    def decorate(fn):
        for decorator in reversed(decorators):
            fn = decorator(fn)
        return fn

    return decorate


def spec_from_options(spec_cls, options: dict):
    """The validated spec from a command's keyword arguments (those named like its fields).
    A comma-separated list given for a tuple-of-numbers field that does not parse is refused
    as ``--<flag> must be a comma-separated list of ...``."""
    names = set(spec_cls.field_names())
    values = {k: v for k, v in options.items() if k in names}
    for name, value in values.items():
        kind = _number_tuple_kind(spec_cls, name)
        if kind is not None and isinstance(value, str) and value.strip():
            flag = spec_cls._field(name).metadata.get("flag") or "--" + name.replace("_", "-")
            values[name] = _parse_list(value, flag.lstrip("-"), kind, "integers" if kind is int else "numbers")
    return spec_cls.from_dict(values).validate()


def _number_tuple_kind(spec_cls, name: str):
    """``int``/``float`` for a ``tuple[int, ...]``/``tuple[float, ...]`` field, else None."""
    import typing

    hint = typing.get_type_hints(spec_cls)[name]
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple and args and args[0] in (int, float):
        return args[0]
    return None


def seed_option(fn):
    return click.option("--seed", type=int, default=DEFAULT_SEED, show_default=True, help=SEED_HELP)(fn)


class LazyBar:
    """A tqdm bar on stderr, opened at its first update (so the bars of earlier stages
    finish first). ``update(n)`` is a run's ``progress``; ``to(done, total)`` serves the
    absolute callbacks (atlas nodes, batches of an epoch). With ``auto_close`` the bar
    closes when it reaches its total; a later update opens a fresh one. As a context manager
    it yields ``to`` and closes the bar on exit.

    Example::

        with LazyBar(desc="ray tracing atlas", unit="node") as progress:
            channel(spec, output, atlas_progress=progress)      # progress(done, total)
    """

    def __init__(self, auto_close: bool = True, **tqdm_kwargs):
        self.auto_close, self.kwargs, self.bar = auto_close, tqdm_kwargs, None

    def _open(self, total: int | None = None):
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(**({"total": total} | self.kwargs if total is not None else self.kwargs))
        return self.bar

    def _maybe_close(self) -> None:
        if self.auto_close and self.bar.total is not None and self.bar.n >= self.bar.total:
            self.close()

    def update(self, n: int = 1) -> None:
        self._open().update(n)
        self._maybe_close()

    def to(self, done: int, total: int) -> None:
        bar = self._open(total)
        if total != bar.total:  # a total that grows as the work is found (atlas boundary solves)
            bar.total = total
        bar.update(done - bar.n)
        self._maybe_close()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self):
        return self.to

    def __exit__(self, *exc) -> None:
        self.close()


def atlas_bar(desc: str = "ray tracing atlas") -> LazyBar:
    """The bar of a channel atlas being ray traced: opened by the first ``(done, total)``
    call, so a cached atlas shows none. It stays open until closed (the total grows while
    the path-set boundaries are bisected, so reaching it does not mean the end).

    Example::

        with atlas_bar("ray tracing E1 atlas") as progress:
            channel(spec, output, atlas_progress=progress)
    """
    return LazyBar(auto_close=False, desc=desc, unit="node")


def check_collect_config(output: Path, config: dict) -> None:
    """Refuse an episode directory whose ``collect.json`` records another config."""
    from rfwm.experiments.data import check_collect_config as check

    check(output, config)


def echo_episode(i: int, row: dict) -> None:
    """The line printed for each episode collected (``row``: its index.json entry)."""
    click.echo(
        f"episode {i}: {row['steps']} steps, reward {row['total_reward']:.1f}, "
        f"lap {100 * row['lap_completion']:.0f}%, {row['termination']}"
    )


def collect_episodes(output: Path, episodes: int, seed: int, run, summarize) -> None:
    """:func:`rfwm.experiments.data.collect_episodes`, printing one line per episode and
    the total."""
    from rfwm.experiments.data import collect_episodes as collect

    r = collect(output, episodes, seed, run, summarize, on_episode=echo_episode)
    rate = f", {r['steps_per_s']:.0f} steps/s" if r["steps"] else ""
    click.echo(f"wrote {r['episodes']} episode(s) to {output}{rate}")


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
