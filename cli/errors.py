"""The error boundary every command runs in.

* Bad input -- an :class:`~rfwm.infra.errors.InputError`, a path that cannot be read or written,
  a malformed file, a usage error -- prints ``error: <file or option>: <expected>, got <actual>``
  as one line on stderr and exits with status 2.
* A defect (any other exception) prints one ``error: internal error ...`` line and exits with
  status 1; with ``rfwm --debug`` (or ``RFWM_DEBUG=1``, or under pytest) it is raised with its
  traceback instead.
* Ctrl-C (SIGINT) exits with status 130 and SIGTERM with 143, each with one line.
* Outputs are all-or-nothing: every output option is checked writable before the command runs
  (:class:`~rfwm.infra.output_set.OutputSet`), and what a failed or interrupted command wrote
  is removed again -- never what was there before. Resumable state (checkpoints, the finished
  episodes or cells of a collection or sweep) stays, and the message says how to continue.

Example::

    $ rfwm spectrogram csi.npz -o /etc/passwd/spec.npy
    error: /etc/passwd/spec.npy: expected a path under a folder, got /etc/passwd which is a file
"""

from __future__ import annotations

import os
import re
import signal
import sys
from pathlib import Path

import click

from rfwm.infra.errors import InputError, user_message
from rfwm.infra.output_set import OutputSet

#: Commands whose output folder holds finished parts that a rerun keeps and continues from.
RESUMABLE_OUTPUTS = frozenset(
    {"collect", "collect-carracing", "sweep", "sweep-wjepa", "sweep-resilience", "transfer-study"}
)
#: Path options naming what a command writes (a folder when the option's help says so).
OUTPUT_OPTIONS = ("output", "plot", "video", "export_xml", "runs_dir")
FOLDER_OPTIONS = ("export_xml", "runs_dir")
#: The suffixes an option's file may have (checked before the command runs).
SUFFIXES = {"plot": (".png",), "video": (".gif", ".png")}
#: Commands that write into ``--cache-dir`` (checked writable, never undone: it is a cache).
CACHE_WRITERS = ("channel", "build")

EXIT_INPUT, EXIT_BUG, EXIT_SIGINT, EXIT_SIGTERM = 2, 1, 130, 143

_active: list[OutputSet] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so the run unwinds (and cleans up) as for Ctrl-C."""


def current_outputs() -> OutputSet | None:
    """The outputs of the command running now (None outside a command)."""
    return _active[-1] if _active else None


def claim(path, directory: bool = False) -> Path:
    """:func:`rfwm.cli.common.claim_output`."""
    outputs = current_outputs()
    if outputs is None:
        return Path(path)
    ctx = click.get_current_context(silent=True)
    name = ctx.command.name if ctx is not None else ""
    return outputs.add(path, directory, resumable=directory and name in RESUMABLE_OUTPUTS)


def debugging(ctx: click.Context | None = None) -> bool:
    """True when defects should raise with their traceback: ``rfwm --debug``, ``RFWM_DEBUG=1``
    or a test run (pytest sets ``PYTEST_CURRENT_TEST``)."""
    if os.environ.get("RFWM_DEBUG", "") not in ("", "0") or "PYTEST_CURRENT_TEST" in os.environ:
        return True
    root = ctx.find_root() if ctx is not None else None
    return bool(root is not None and root.params.get("debug"))


def _is_folder(param: click.Parameter) -> bool:
    """A folder output: a folder option, or one whose help (before ``; none: ...``) says so."""
    what = (param.help or "").split(";")[0]
    if param.name in FOLDER_OPTIONS:
        return True
    return bool(re.search(r"\b(directory|folder)\b", what)) and not re.search(r"\.[a-z]{2,4}\b", what)


def _claim_options(ctx: click.Context, outputs: OutputSet) -> None:
    """Check every output option given (and a written cache folder) before the command runs."""
    from rfwm.experiments.common import check_output_path
    from rfwm.infra.io import check_writable

    resumable = ctx.command.name in RESUMABLE_OUTPUTS
    for param in ctx.command.params:
        value = ctx.params.get(param.name)
        if value is None or not isinstance(param.type, click.Path) or isinstance(value, tuple):
            continue
        if param.name in SUFFIXES:
            check_output_path(value, SUFFIXES[param.name])
        if param.name in OUTPUT_OPTIONS:
            folder = _is_folder(param)
            outputs.add(value, folder, resumable=folder and resumable)
        elif param.name == "cache_dir" and ctx.command.name in CACHE_WRITERS:
            check_writable(value, directory=True)
        elif param.name == "cache_dir" and Path(value).exists() and not Path(value).is_dir():
            raise InputError(f"{value}: expected a cache folder, got a file")


def _kept_line(kept: list[Path], ctx: click.Context | None) -> str:
    if not kept:
        return ""
    names = ", ".join(map(str, kept))
    has_resume = ctx is not None and any(p.name == "resume" for p in ctx.command.params)
    how = "rerun with --resume to continue" if has_resume and any(p.is_file() for p in kept) else None
    return f"; kept {names} ({how or 'rerun the same command to continue'})"


def _exit(exc: BaseException, kept: list[Path], ctx: click.Context | None):
    """Report ``exc`` as one line and exit, or re-raise it (a defect under --debug)."""
    if isinstance(exc, KeyboardInterrupt):
        what, code = ("terminated", EXIT_SIGTERM) if isinstance(exc, Terminated) else ("interrupted", EXIT_SIGINT)
        click.echo(f"{what}{_kept_line(kept, ctx) or '; nothing was written'}", err=True)
        sys.exit(code)
    message = user_message(exc)
    if message is not None and (isinstance(exc, InputError) or not debugging(ctx)):
        click.echo(f"error: {message}{_kept_line(kept, ctx)}", err=True)
        sys.exit(EXIT_INPUT)
    if debugging(ctx):
        raise exc
    text = str(exc).strip().splitlines()
    click.echo(
        f"error: internal error, not a problem with the input: {type(exc).__name__}: {text[0] if text else ''} "
        "(rerun with rfwm --debug for the traceback and report it)",
        err=True,
    )
    sys.exit(EXIT_BUG)


def run_command(fn, args: tuple, kwargs: dict):
    """Call a command's function inside the boundary (see the module docstring)."""
    ctx = click.get_current_context(silent=True)
    outputs = OutputSet()
    _active.append(outputs)
    try:
        if ctx is not None:
            _claim_options(ctx, outputs)
        return fn(*args, **kwargs)
    except SystemExit as exc:
        if exc.code not in (0, None):
            outputs.rollback()
        raise
    except BaseException as exc:  # noqa: BLE001 - every exception is reported or re-raised
        try:
            kept = outputs.rollback()
        except OSError:
            kept = []
        _exit(exc, kept, ctx)
    finally:
        _active.remove(outputs)


def _raise_terminated(signum, frame):
    raise Terminated()


class RfwmGroup(click.Group):
    """The ``rfwm`` group: usage errors as one ``error:`` line (exit status 2), an interrupt
    outside a command as one line (130), SIGTERM unwinding like Ctrl-C (143)."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            previous = signal.signal(signal.SIGTERM, _raise_terminated)
        except ValueError:  # not the main thread
            previous = None
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click.ClickException as exc:
            hint = f" (see {exc.ctx.command_path} --help)" if getattr(exc, "ctx", None) is not None else ""
            click.echo(f"error: {' '.join(exc.format_message().split())}{hint}", err=True)
            sys.exit(exc.exit_code)
        except click.Abort as exc:
            term = isinstance(exc.__context__, Terminated)
            click.echo("terminated" if term else "interrupted", err=True)
            sys.exit(EXIT_SIGTERM if term else EXIT_SIGINT)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
        sys.exit(rv if isinstance(rv, int) and not isinstance(rv, bool) else 0)
