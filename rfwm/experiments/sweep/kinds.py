"""The cell kinds a grid may name: ``kind -> (spec class, run function)``.

Each run function has the experiment signature ``run(spec, output, *, progress=None) -> dict``
(the metrics). Classes and functions are imported when first used, so reading a grid does not
load torch or the simulator, and each worker process resolves them itself.

Example::

    SpecCls, run = resolve("closed-loop")
    metrics = run(SpecCls.from_dict({"max_steps": 30}).validate(), Path("runs/c0"))
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from rfwm.infra.errors import InputError


@dataclass(frozen=True)
class CellKind:
    """Where a kind's spec and run function live and how the engine calls it.

    ``output``: the run's output inside the cell directory ("" = the directory itself).
    ``parallel``: (field, value) pairs set when several cells share the CPUs, unless the grid
    sets the field itself. ``atlas``: its cells drive the PyBullet world (the channel atlas
    is built once before they start). ``resume``/``checkpoint``: the spec field that continues
    an interrupted run, and the checkpoint file whose presence lets it continue. ``checks``:
    spec methods that raise InputError for values the field bounds cannot judge, called on
    every cell before the first runs. ``episode_dirs``: path fields naming folders of
    ``episode_*.npz`` files (checked to hold some before the first cell runs)."""

    module: str
    spec: str
    run: str
    output: str = ""
    parallel: tuple = ()
    atlas: bool = False
    resume: str | None = None
    checkpoint: str | None = None
    checks: tuple = ()
    episode_dirs: tuple = ()


KINDS: dict[str, CellKind] = {
    "closed-loop": CellKind(
        "rfwm.experiments.closed_loop", "ClosedLoopSpec", "run_closed_loop", parallel=(("overlap", False),), atlas=True
    ),
    "train-wjepa": CellKind(
        "rfwm.experiments.wjepa",
        "TrainWJEPASpec",
        "train_wjepa",
        output="wjepa.pt",
        resume="resume",
        checkpoint="wjepa.ckpt.pt",
        checks=("repr_config",),
        episode_dirs=("data", "latents"),
    ),
    "train-cjepa": CellKind(
        "rfwm.experiments.cjepa",
        "TrainCJEPASpec",
        "train_cjepa",
        output="cjepa.pt",
        atlas=True,
        resume="resume",
        checkpoint="cjepa.ckpt.pt",
        episode_dirs=("data",),
    ),
}


def resolve(kind: str):
    """``(SpecClass, run function)`` of ``kind``."""
    if kind not in KINDS:
        raise InputError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    k = KINDS[kind]
    module = importlib.import_module(k.module)
    return getattr(module, k.spec), getattr(module, k.run)
