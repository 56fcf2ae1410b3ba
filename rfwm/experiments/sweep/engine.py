"""Running the cells of a grid: locally (a process pool) or as Ray tasks, restartably.

A cell is finished when its directory holds ``metrics.json`` and a ``cell.json`` with the
cell's hash (the run writes ``metrics.json`` last and atomically, so a worker killed mid-run
leaves an unfinished cell, never a half-written result). Finished cells are skipped; a cell
that raises or whose worker dies is retried up to ``retries`` times.

``run_cell(config, out_dir) -> dict`` is any picklable module-level function (the CLI's
closed-loop runner); it must be importable on every worker.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rfwm.infra.errors import InputError
from rfwm.infra.io import save_json

from rfwm.experiments.sweep.grid import Cell

ENGINES = ("local", "ray")


@dataclass
class CellStatus:
    name: str
    state: str = "pending"          # pending | running | done | skipped | failed
    attempts: int = 0
    error: str | None = None
    metrics: dict | None = field(default=None, repr=False)


def is_finished(cell: Cell, root: Path) -> bool:
    d = cell.directory(root)
    try:
        meta = json.loads((d / "cell.json").read_text())
    except (OSError, ValueError):
        return False
    return meta.get("hash") == cell.hash and (d / "metrics.json").exists()


def prepare_cell(cell: Cell, root: Path, kind: str) -> Path:
    """A clean directory for a cell that has to run, with its ``cell.json``."""
    d = cell.directory(root)
    if d.exists():
        shutil.rmtree(d)            # a stale or half-finished attempt: start over
    d.mkdir(parents=True)
    save_json(d / "cell.json", {"kind": kind, "hash": cell.hash, "config": cell.config})
    return d


def run_grid(cells: list[Cell], root: Path, run_cell: Callable[[dict, str], dict], kind: str,
             engine: str = "local", workers: int = 1, address: str | None = None, retries: int = 1,
             on_update: Callable[[dict[str, CellStatus]], None] | None = None) -> dict[str, CellStatus]:
    """Run every unfinished cell; returns the status of every cell."""
    if engine not in ENGINES:
        raise InputError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if workers < 1 or retries < 0:
        raise InputError(f"--workers must be >= 1 and --retries >= 0, got {workers}, {retries}")
    root = Path(root)
    status = {c.name: CellStatus(c.name) for c in cells}
    todo = []
    for c in cells:
        if is_finished(c, root):
            status[c.name].state = "skipped"
            status[c.name].metrics = json.loads((c.directory(root) / "metrics.json").read_text())
        else:
            todo.append(c)
    if on_update:
        on_update(status)
    if todo:
        runner = _run_local if engine == "local" else _run_ray
        runner(todo, root, run_cell, kind, workers, address, retries, status, on_update)
    return status


def _finish(status: CellStatus, metrics: dict) -> None:
    status.state, status.metrics, status.error = "done", metrics, None


def _failed(st: CellStatus, exc: BaseException, retries: int) -> bool:
    """Record a failed attempt; True if the cell gets another one."""
    st.error = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    again = st.attempts <= retries
    st.state = "pending" if again else "failed"
    return again


def _run_local(todo, root, run_cell, kind, workers, address, retries, status, on_update) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    if address is not None:
        raise InputError("--address is for --engine ray")
    ctx = multiprocessing.get_context("spawn")     # fresh interpreters: no forked PyBullet/torch state
    pending = list(todo)
    while pending:
        with ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=ctx) as pool:
            futures = {}
            for c in pending:
                st = status[c.name]
                st.attempts += 1
                st.state = "running"
                futures[pool.submit(run_cell, c.config, str(prepare_cell(c, root, kind)))] = c
            pending = []
            if on_update:
                on_update(status)
            for fut in as_completed(futures):
                c = futures[fut]
                try:
                    _finish(status[c.name], fut.result())
                except BrokenProcessPool as exc:       # a worker died: every unfinished cell of the pool
                    if _failed(status[c.name], exc, retries):
                        pending.append(c)
                except Exception as exc:  # noqa: BLE001 - a cell's own error is recorded, the grid goes on
                    if _failed(status[c.name], exc, retries):
                        pending.append(c)
                if on_update:
                    on_update(status)


def _run_ray(todo, root, run_cell, kind, workers, address, retries, status, on_update) -> None:
    try:
        import ray
    except ImportError:
        raise InputError("--engine ray needs Ray (pip install ray)") from None
    started = False
    if not ray.is_initialized():
        kw = {"include_dashboard": False, "log_to_driver": False}
        if address is None:
            kw["num_cpus"] = workers           # a local instance sized to --workers
        else:
            kw["address"] = address
        ray.init(**kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        pending = list(todo)
        while pending:
            refs = {}
            for c in pending:
                st = status[c.name]
                st.attempts += 1
                st.state = "running"
                refs[remote.remote(c.config, str(prepare_cell(c, root, kind)))] = c
            pending = []
            if on_update:
                on_update(status)
            waiting = list(refs)
            while waiting:
                ready, waiting = ray.wait(waiting, num_returns=1)
                c = refs[ready[0]]
                try:
                    _finish(status[c.name], ray.get(ready[0]))
                except Exception as exc:  # noqa: BLE001 - RayTaskError / WorkerCrashedError: retried
                    if _failed(status[c.name], exc, retries):
                        pending.append(c)
                if on_update:
                    on_update(status)
    finally:
        if started:
            ray.shutdown()
