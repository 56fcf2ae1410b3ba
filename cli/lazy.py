"""Commands imported only when they run: ``rfwm spectrogram`` loads the representations,
not the closed loop, the simulators or the trainers.

:class:`LazyCommands` is the group's command table: it knows every command by name and the
``module:attribute`` it lives in, and imports a command's module the first time the command
is looked up (``rfwm NAME``, ``rfwm NAME --help``); listing them all (``rfwm --help``)
imports them all.

Example::

    table = LazyCommands({"spectrogram": "rfwm.cli.representations:spectrogram_cmd"})
    "spectrogram" in table          # True, nothing imported yet
    table["spectrogram"]            # imports rfwm.cli.representations
"""

from __future__ import annotations

import importlib

import click


class LazyCommands(dict):
    """A ``{name: click.Command}`` table whose entries are imported on first lookup."""

    def __init__(self, lazy: dict[str, str]):
        super().__init__()
        self.lazy = dict(lazy)

    def _load(self, name: str) -> click.Command:
        module, attr = self.lazy[name].split(":")
        cmd = getattr(importlib.import_module(module), attr)
        dict.__setitem__(self, name, cmd)
        return cmd

    def __missing__(self, name: str) -> click.Command:
        if name in self.lazy:
            return self._load(name)
        raise KeyError(name)

    def get(self, name, default=None):
        return self[name] if name in self else default

    def __contains__(self, name) -> bool:
        return dict.__contains__(self, name) or name in self.lazy

    def _names(self) -> list[str]:
        return sorted(set(dict.keys(self)) | set(self.lazy))

    def __iter__(self):
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    def keys(self):
        return self._names()

    def values(self):
        return [self[n] for n in self._names()]

    def items(self):
        return [(n, self[n]) for n in self._names()]


def lazy_group(group: click.Group, lazy: dict[str, str]) -> click.Group:
    """Give ``group`` the commands of ``lazy`` (name -> ``module:attribute``), imported on
    first use; the commands it already has stay."""
    table = LazyCommands(lazy)
    for name, cmd in group.commands.items():
        dict.__setitem__(table, name, cmd)
    group.commands = table
    return group
