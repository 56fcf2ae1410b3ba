"""A whole sweep: read and validate a grid, run its cells, write the sweep's records and run
the grid's study.

Every cell's spec is built (``SpecClass.from_dict(values, source=grid_file)``) and validated
before the first cell runs, so a bad value fails up front naming the grid file, the cell and
the key. Relative paths in the grid resolve against the working directory of the process
that reads it (the cells get absolute paths, whichever worker or node runs them).

Example::

    result = run_sweep(SweepSpec(grid=Path("grid.toml"), workers=2).validate(), Path("runs/study"))
    result["counts"]          # {"done": 4, "skipped": 0, "failed": 0}
"""

from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from rfwm.experiments.spec import Spec, param
from rfwm.experiments.sweep.engine import ENGINES, claim_owner, live_owner, run_grid
from rfwm.experiments.sweep.grid import Cell, Grid, load_grid
from rfwm.experiments.sweep.kinds import KINDS, resolve
from rfwm.experiments.sweep.records import write_cells_csv
from rfwm.infra.errors import InputError
from rfwm.infra.io import save_json

LOCK = "sweep.lock"  # the pid of the sweep running in a folder


@dataclass(frozen=True)
class SweepSpec(Spec):
    """How to run a grid file."""

    grid: Path | None = param(None, "Grid file (TOML).")
    engine: str = param(
        "local",
        "local: a process pool on this machine; ray: Ray tasks (a local instance without --address).",
        choices=ENGINES,
    )
    address: str | None = param(None, "Ray cluster: auto or HOST:PORT; none: start a local instance.")
    workers: int | None = param(None, "Parallel cells; none: the CPUs this process may use (its affinity set).")
    retries: int = param(1, "Extra attempts for a failed cell.")
    seed: int = param(0, "Recorded in sweep_config.json; each cell's seed is its own value.")
    only: tuple[str, ...] = param(
        (),
        "Run only the cells whose folder name matches one of these shell patterns (repeatable, e.g. 'E3/*'); "
        "the grid's study then waits for a run of every cell.",
    )

    def resolved_workers(self) -> int:
        from rfwm.infra import cpus

        return cpus.usable_cpus() if self.workers is None else self.workers

    def validate(self) -> SweepSpec:
        super().validate()
        workers = self.resolved_workers()
        if workers < 1 or self.retries < 0:
            raise InputError(f"--workers must be >= 1 and --retries >= 0, got {workers}, {self.retries}")
        if self.engine == "local" and self.address is not None:
            raise InputError("--address is for --engine ray")
        return self


@dataclass(frozen=True)
class Plan:
    """A validated grid: its cells with their specs, and the study's options. ``selected``:
    False when :meth:`only` kept a part of the grid."""

    grid: Grid
    tasks: list
    study_options: Spec | None = None
    selected: bool = False

    @property
    def cells(self) -> list[Cell]:
        return [c for c, _ in self.tasks]

    def only(self, patterns: tuple[str, ...]) -> "Plan":
        """The plan of the cells whose name matches one of the shell ``patterns``
        (:func:`fnmatch.fnmatchcase`); every pattern must match a cell.

        Example::

            plan_sweep("benchmarks/grids/schedules.toml").only(("E3/*",))   # the E3 cells
        """
        from fnmatch import fnmatchcase

        if not patterns:
            return self
        for pat in patterns:
            if not any(fnmatchcase(c.name, pat) for c in self.cells):
                raise InputError(
                    f"--only: expected a pattern matching cells of {self.grid.source} "
                    f"(e.g. {self.cells[0].name!r}), got {pat!r} matching none"
                )
        tasks = [(c, s) for c, s in self.tasks if any(fnmatchcase(c.name, pat) for pat in patterns)]
        return dataclasses.replace(self, tasks=tasks, selected=len(tasks) < len(self.tasks))


def absolute_paths(spec: Spec, base: Path | None = None) -> Spec:
    """``spec`` with every relative path field (or tuple of paths) made absolute against
    ``base`` (default: the working directory)."""
    base = Path.cwd() if base is None else Path(base)

    def fix(v):
        if isinstance(v, Path) and not v.expanduser().is_absolute():
            return base / v
        if isinstance(v, Path) and not v.is_absolute():
            return v.expanduser()
        if isinstance(v, tuple) and any(isinstance(x, Path) for x in v):
            return tuple(fix(x) for x in v)
        return v

    changes = {f.name: fix(getattr(spec, f.name)) for f in dataclasses.fields(spec)}
    return spec.replace(**{k: v for k, v in changes.items() if v is not getattr(spec, k)})


def _named_keys(spec_cls, message: str) -> str:
    """A validation message with the CLI flags (``--max-steps``) written as grid keys."""
    for f in dataclasses.fields(spec_cls):
        flag = f.metadata.get("flag") or "--" + f.name.replace("_", "-")
        message = re.sub(re.escape(flag) + r"(?![\w-])", f.name, message)
    return message


def _check_episodes(value, name: str) -> None:
    """Each folder of ``value`` (a path or paths; None: nothing to check) holds episode files."""
    for d in value if isinstance(value, tuple) else (value,):
        if d is not None and not (Path(d).is_dir() and any(Path(d).glob("episode_*.npz"))):
            raise InputError(f"{name}: expected a folder of episode_*.npz files, got {d}")


def build_spec(spec_cls, values: dict, source: str, where: str = "", checks: tuple = ()):
    """The validated spec of one cell (or a study's options), paths made absolute; an
    invalid value raises an InputError naming ``source``, ``where`` and the key. ``checks``:
    further spec methods to call (each raises InputError for a bad combination)."""
    spec = absolute_paths(spec_cls.from_dict(values, source=source))
    try:
        spec = spec.validate()
        for name in checks:
            getattr(spec, name)()
        return spec
    except InputError as exc:
        at = f"{source}: {where}: " if where else f"{source}: "
        raise InputError(at + _named_keys(spec_cls, str(exc).splitlines()[0])) from None


def plan_sweep(grid_file: str | Path, parallel: bool = False, text: str | None = None) -> Plan:
    """Every cell of ``grid_file`` (or of ``text``, the grid to be written there) with its
    validated spec. ``parallel``: several cells share the CPUs, so the kind's ``parallel``
    settings apply where the grid leaves them unset."""
    from rfwm.experiments.sweep.studies import STUDIES

    grid = load_grid(grid_file, text)
    spec_cls, _ = resolve(grid.kind)
    tasks = []
    for c in grid.cells():
        spec = build_spec(spec_cls, c.config, grid.source, f"cell {c.name}", KINDS[grid.kind].checks)
        if parallel:
            spec = spec.replace(
                **{k: v for k, v in KINDS[grid.kind].parallel if k in spec.field_names() and k not in c.config}
            )
        tasks.append((c, spec))
    options = None
    if grid.study is not None:
        study = STUDIES[grid.study]
        options = build_spec(study.options, grid.study_options, grid.source, "study_options")
        study.check(grid, tasks, options)
    for c, spec in tasks:  # the inputs last: a value or combination error names its key first
        for name in KINDS[grid.kind].episode_dirs:
            try:
                _check_episodes(getattr(spec, name, None), name)
            except InputError as exc:
                raise InputError(f"{grid.source}: cell {c.name}: {exc}") from None
    return Plan(grid, tasks, options)


def forget_cells(plan: Plan, output: Path) -> None:
    """Mark every cell of ``plan`` unfinished (its ``cell.json`` removed), so it runs again."""
    for c in plan.cells:
        (c.directory(output) / "cell.json").unlink(missing_ok=True)


def prebuild_atlases(
    specs,
    on_message: Callable[[str], None] | None = None,
    atlas_progress: Callable[[str, int, int], None] | None = None,
) -> int:
    """Build each channel atlas the cells need once, before they share it (content-addressed
    cache); returns the number of (world, carrier, spacing) settings. ``atlas_progress(label, done, total)``
    follows the nodes of each atlas being ray traced (``label``: its scenario world, e.g.
    ``"E1"``; a cached atlas reports nothing)."""
    from rfwm.experiments.scenarios import get_scenario, loop_scenario
    from rfwm.sim_bridge.radio.atlas import GridConfig, get_atlas

    seen = set()
    for spec in specs:
        if getattr(spec, "env", "roadloop") != "roadloop":
            continue
        key = (loop_scenario(spec.scenario).world, getattr(spec, "carrier", None), getattr(spec, "spacing", None))
        if key in seen:
            continue
        seen.add(key)
        sc = get_scenario(key[0], key[1])
        grid = GridConfig() if key[2] is None else GridConfig(spacing=key[2])
        label = key[0]
        follow = (
            None if atlas_progress is None else (lambda done, total, label=label: atlas_progress(label, done, total))
        )
        _, built = get_atlas(sc.scene, sc.radio, None, grid, progress=follow)
        if built and on_message:
            on_message(
                f"built the {key[0]} atlas (carrier {sc.radio.carrier_hz / 1e9:g} GHz, spacing {grid.spacing} m)"
            )
    return len(seen)


def _progress_updates(progress, on_update):
    """One ``on_update(status)`` that also reports newly finished cells to ``progress(n)``."""
    finished = 0

    def update(status):
        nonlocal finished
        now = sum(s.state in ("done", "skipped", "failed") for s in status.values())
        if progress and now > finished:
            progress(now - finished)
        finished = max(finished, now)
        if on_update:
            on_update(status)

    return update


def run_sweep(
    spec: SweepSpec,
    output: Path,
    *,
    progress=None,
    on_update=None,
    on_message=None,
    atlas_progress=None,
    plan: Plan | None = None,
) -> dict:
    """Run every unfinished cell of ``spec.grid`` into ``output/<cell>/``; write
    ``output/sweep.json`` (every cell's state, attempts, error, values) and ``output/cells.csv``;
    then, if every cell finished, the grid's study. Returns the counts, the failed cells and
    the study's summary. ``on_update(status)`` sees every state change, ``on_message(text)``
    the atlas builds, ``atlas_progress(label, done, total)`` their nodes (:func:`prebuild_atlases`).
    ``plan``: the caller's plan of the grid, already narrowed to ``spec.only``; without it the
    grid is planned and narrowed here."""
    from rfwm.experiments.sweep.records import CellResult
    from rfwm.experiments.sweep.studies import STUDIES

    output = Path(output)
    workers = spec.resolved_workers()
    if plan is None:
        plan = plan_sweep(spec.grid, parallel=spec.engine != "local" or workers > 1).only(spec.only)
    output.mkdir(parents=True, exist_ok=True)
    owner = live_owner(output, LOCK)
    if owner is not None:
        raise InputError(f"{output}: expected a sweep folder no other sweep is running, got process {owner} running it")
    claim_owner(output / LOCK)
    try:
        if KINDS[plan.grid.kind].atlas:
            prebuild_atlases([s for _, s in plan.tasks], on_message, atlas_progress)
        t0 = time.perf_counter()
        status = run_grid(
            plan.tasks, output, spec.engine, workers, spec.address, spec.retries, _progress_updates(progress, on_update)
        )
    finally:
        (output / LOCK).unlink(missing_ok=True)
    rows = [
        {
            "name": c.name,
            "kind": c.kind,
            "state": status[c.name].state,
            "attempts": status[c.name].attempts,
            "error": status[c.name].error,
            "hash": c.hash,
            "config": c.config,
        }
        for c in plan.cells
    ]
    g = plan.grid
    save_json(
        output / "sweep.json",
        {
            "grid": str(spec.grid),
            "kind": g.kind,
            "study": g.study,
            "axes": g.axes,
            "fixed": g.fixed,
            "blocks": [dataclasses.asdict(b) for b in g.blocks],
            "engine": spec.engine,
            "workers": workers,
            "wall_s": time.perf_counter() - t0,
            "cells": rows,
        },
    )
    write_cells_csv(output / "cells.csv", plan.cells, status, g.axis_names())
    counts = {k: sum(r["state"] == k for r in rows) for k in ("done", "skipped", "failed")}
    result = {
        "kind": g.kind,
        "cells": len(rows),
        "counts": counts,
        "sweep": str(output / "sweep.json"),
        "failed": [r for r in rows if r["state"] == "failed"],
        "study": None,
    }
    if g.study is not None and not counts["failed"] and not plan.selected:
        results = [CellResult(c.name, s, c.directory(output), status[c.name].metrics) for c, s in plan.tasks]
        result["study"] = STUDIES[g.study].post(output, g, results, plan.study_options)
    return result
