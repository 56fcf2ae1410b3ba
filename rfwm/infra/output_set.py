"""All-or-nothing outputs: what a run may write, checked before it starts and undone if it fails.

An :class:`OutputSet` holds a run's output paths. :meth:`OutputSet.add` refuses an output that
cannot be written (:func:`rfwm.infra.io.check_writable`) and notes what is already there:
for a file output ``out/model.pt`` the entries of ``out/`` named ``model.pt``, ``model.*``,
``model_*`` or ``.model.*`` (its sidecars, plots, checkpoint, temporaries); for a folder
output, the folder's entries. :meth:`OutputSet.rollback`, called when the run fails or is
interrupted, removes what the run added (and the folders it created), never what was there
before. Resumable state is kept: checkpoints (``*.ckpt.pt``, with the ``*_replay`` folder a
checkpoint continues from) and the whole folder of a ``resumable`` folder output (collected
episodes, sweep cells), whose finished parts a rerun keeps.

Example::

    outputs = OutputSet()
    outputs.add(Path("out/spec.npy"))                  # InputError if out/ is a file
    try:
        run()
    except BaseException:
        kept = outputs.rollback()                      # [] or the checkpoints kept
        raise
"""

from __future__ import annotations

import contextlib
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from rfwm.infra.io import check_writable

CHECKPOINT_SUFFIX = ".ckpt.pt"


@dataclass
class _Output:
    path: Path
    directory: bool
    resumable: bool
    created: Path | None  # the first folder of the path that did not exist (made by the run)
    before: set[str] = field(default_factory=set)


def _first_missing(path: Path) -> Path | None:
    """The outermost ancestor (or ``path`` itself) that does not exist yet."""
    missing = None
    for p in (path, *path.parents):
        if p.exists() or p.is_symlink():
            break
        missing = p
    return missing


def _remove(entry: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


class OutputSet:
    """The outputs of one run (see the module docstring)."""

    def __init__(self) -> None:
        self.outputs: list[_Output] = []

    def add(self, path, directory: bool = False, resumable: bool = False) -> Path:
        """Check ``path`` is writable and note what is there now; returns it as a Path."""
        p = Path(path)
        if any(o.path == p for o in self.outputs):
            return p
        check_writable(p, directory)
        o = _Output(p, directory, resumable, _first_missing(p if directory else p.parent))
        o.before = {e.name for e in self._family(o)}
        self.outputs.append(o)
        return p

    @staticmethod
    def _family(o: _Output) -> list[Path]:
        folder = o.path if o.directory else o.path.parent
        try:
            entries = list(folder.iterdir())
        except OSError:
            return []
        if o.directory:
            return entries
        name, stem = o.path.name, o.path.stem
        return [
            e
            for e in entries
            if e.name == name or e.name.startswith((f"{stem}.", f"{stem}_", f".{stem}.", f".{name}."))
        ]

    def rollback(self) -> list[Path]:
        """Remove what the run added to its outputs; returns the resumable paths kept."""
        kept: list[Path] = []
        for o in reversed(self.outputs):
            if o.directory and o.resumable:
                if o.path.is_dir() and any(not e.name.startswith(".") for e in o.path.iterdir()):
                    kept.append(o.path)
                    continue
            new = [e for e in self._family(o) if e.name not in o.before]
            checkpoints = [e for e in new if e.name.endswith(CHECKPOINT_SUFFIX)]
            keep = set(checkpoints)
            for c in checkpoints:
                keep.add(c.with_name(c.name[: -len(CHECKPOINT_SUFFIX)] + "_replay"))
            for e in new:
                if e not in keep:
                    _remove(e)
            kept += checkpoints
            if o.created is not None and not checkpoints:
                self._remove_created(o)
        return kept

    @staticmethod
    def _remove_created(o: _Output) -> None:
        """Remove the folders the run created for ``o``, innermost first, while empty."""
        folder = o.path if o.directory else o.path.parent
        for p in (folder, *folder.parents):
            if not p.is_dir() or any(p.iterdir()):
                break
            p.rmdir()
            if p == o.created:
                break
