"""Every default a command shows is its spec's default: the CLI never writes one itself.

Options built with ``spec_option`` carry ``spec_field = (SpecClass, field)``; their default
must equal the spec field's default and their help must not restate it. Any other option
may only default to nothing (None, an unset flag) or be an output path.
"""

from __future__ import annotations

import click
import pytest

from rfwm.cli.main import main

# options that are not experiment parameters: where to write, and click's own
FREE = {"output", "help", "version", "as_json", "force", "debug"}


def _commands(group: click.Group, prefix: str = ""):
    for name, cmd in sorted(group.commands.items()):
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, f"{prefix}{name} ")
        else:
            yield f"{prefix}{name}", cmd


COMMANDS = list(_commands(main))


def test_every_command_is_listed():
    assert len(COMMANDS) >= 25


@pytest.mark.parametrize("name,cmd", COMMANDS, ids=[n for n, _ in COMMANDS])
def test_cli_defaults_come_from_the_spec(name, cmd):
    problems = []
    for opt in cmd.params:
        if not isinstance(opt, click.Option):
            continue
        bound = getattr(opt, "spec_field", None)
        if bound is not None:
            spec_cls, field = bound
            want = spec_cls.field_default(field)
            got = opt.default
            if opt.multiple:
                got = tuple(got or ())
            elif isinstance(want, tuple):
                want = ",".join(map(str, want))
            if got != want:
                problems.append(f"--{opt.name}: CLI default {got!r} != {spec_cls.__name__}.{field} {want!r}")
            if "default:" in (opt.help or ""):
                problems.append(f"--{opt.name}: help restates a default: {opt.help!r}")
        elif opt.name not in FREE and opt.default not in (None, False, ()) and not opt.required:
            problems.append(f"--{opt.name}: default {opt.default!r} is written in the CLI, not in a spec")
    assert not problems, f"rfwm {name}:\n" + "\n".join(problems)
