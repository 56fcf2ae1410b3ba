"""Running the cells of a grid: locally (a process pool) or as Ray tasks, restartably.

A cell is finished when its directory holds ``metrics.json`` and a ``cell.json`` with the
cell's hash (``metrics.json`` is written last and atomically, so a worker killed mid-run
leaves an unfinished cell, never a half-written result). Finished cells are skipped; a cell
that raises or whose worker dies is retried up to ``retries`` times.

Every cell runs through :func:`run_cell` ``(kind, spec, out_dir)``, which looks the kind's
run function up in :mod:`rfwm.experiments.sweep.kinds` in the worker process.
"""

from __future__ import annotations

import json
import shutil
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rfwm.experiments.sweep.grid import Cell
from rfwm.experiments.sweep.kinds import KINDS, resolve
from rfwm.infra.errors import InputError
from rfwm.infra.io import save_json

ENGINES = ("local", "ray")


@dataclass
class CellStatus:
    name: str
    state: str = "pending"  # pending | running | done | skipped | failed
    attempts: int = 0
    error: str | None = None
    metrics: dict | None = field(default=None, repr=False)


def run_cell(kind: str, spec, out_dir: str) -> dict:
    """One cell: the kind's run function into ``out_dir`` (or the file the kind names in
    it), then ``metrics.json`` if the run did not write it. A failure's traceback goes to
    ``out_dir/error.log``. Returns the metrics as written."""
    d = Path(out_dir)
    k = KINDS[kind]
    try:
        _, run = resolve(kind)
        metrics = run(spec, d / k.output if k.output else d)
    except BaseException:
        (d / "error.log").write_text(traceback.format_exc())
        raise
    if not (d / "metrics.json").exists():
        save_json(
            d / "metrics.json", {"kind": kind, **{m: v for m, v in (metrics or {}).items() if not m.startswith("_")}}
        )
    return json.loads((d / "metrics.json").read_text())


def is_finished(cell: Cell, root: Path) -> bool:
    d = cell.directory(root)
    try:
        meta = json.loads((d / "cell.json").read_text())
    except (OSError, ValueError):
        return False
    return meta.get("hash") == cell.hash and (d / "metrics.json").exists()


def resumable(cell: Cell, root: Path) -> bool:
    """An unfinished attempt of this very cell left a checkpoint its kind can continue from."""
    k, d = KINDS[cell.kind], cell.directory(root)
    if k.checkpoint is None or not (d / k.checkpoint).exists():
        return False
    try:
        return json.loads((d / "cell.json").read_text()).get("hash") == cell.hash
    except (OSError, ValueError):
        return False


def prepare_cell(cell: Cell, root: Path, spec):
    """The cell's directory with its ``cell.json``, ready to run; returns the spec to run
    (with the kind's resume field set when an interrupted attempt can continue)."""
    d = cell.directory(root)
    k = KINDS[cell.kind]
    if resumable(cell, root) and k.resume in spec.field_names():
        return spec.replace(**{k.resume: True})
    if d.exists():
        shutil.rmtree(d)  # a stale or half-finished attempt: start over
    d.mkdir(parents=True)
    save_json(d / "cell.json", {"kind": cell.kind, "hash": cell.hash, "config": cell.config, "spec": spec.to_dict()})
    return spec


def run_grid(
    tasks: list[tuple[Cell, object]],
    root: Path,
    engine: str = "local",
    workers: int = 1,
    address: str | None = None,
    retries: int = 1,
    on_update: Callable[[dict[str, CellStatus]], None] | None = None,
) -> dict[str, CellStatus]:
    """Run every unfinished cell of ``tasks`` (cell, validated spec); returns the status of
    every cell, in the order of ``tasks``."""
    if engine not in ENGINES:
        raise InputError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if workers < 1 or retries < 0:
        raise InputError(f"--workers must be >= 1 and --retries >= 0, got {workers}, {retries}")
    if engine == "local" and address is not None:
        raise InputError("--address is for --engine ray")
    root = Path(root)
    status = {c.name: CellStatus(c.name) for c, _ in tasks}
    todo = []
    for c, spec in tasks:
        if is_finished(c, root):
            status[c.name].state = "skipped"
            status[c.name].metrics = json.loads((c.directory(root) / "metrics.json").read_text())
        else:
            todo.append((c, spec))
    if on_update:
        on_update(status)
    if todo:
        runner = _run_local if engine == "local" else _run_ray
        runner(todo, root, workers, address, retries, status, on_update)
    return status


def _start(todo, root, status, submit) -> dict:
    """Mark each cell running, prepare its directory and submit it; handle -> (cell, spec)."""
    handles = {}
    for c, spec in todo:
        st = status[c.name]
        st.attempts += 1
        st.state = "running"
        handles[submit(c.kind, prepare_cell(c, root, spec), str(c.directory(root)))] = (c, spec)
    return handles


def _finish(status: CellStatus, metrics: dict) -> None:
    status.state, status.metrics, status.error = "done", metrics, None


def _failed(st: CellStatus, exc: BaseException, retries: int) -> bool:
    """Record a failed attempt; True if the cell gets another one."""
    st.error = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    again = st.attempts <= retries
    st.state = "pending" if again else "failed"
    return again


def _run_local(todo, root, workers, address, retries, status, on_update) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: no forked PyBullet/torch state
    pending = list(todo)
    while pending:
        with ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=ctx) as pool:
            futures = _start(pending, root, status, lambda *a: pool.submit(run_cell, *a))
            pending = []
            if on_update:
                on_update(status)
            for fut in as_completed(futures):
                c, spec = futures[fut]
                try:
                    _finish(status[c.name], fut.result())
                except Exception as exc:  # noqa: BLE001 - a cell's own error (or a dead worker) is recorded
                    if _failed(status[c.name], exc, retries):
                        pending.append((c, spec))
                if on_update:
                    on_update(status)


def _run_ray(todo, root, workers, address, retries, status, on_update) -> None:
    try:
        import ray
    except ImportError:
        raise InputError("--engine ray needs Ray (pip install ray)") from None
    started = False
    if not ray.is_initialized():
        kw = {"include_dashboard": False, "log_to_driver": False}
        if address is None:
            kw["num_cpus"] = workers  # a local instance sized to --workers
        else:
            kw["address"] = address
        ray.init(**kw)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        pending = list(todo)
        while pending:
            refs = _start(pending, root, status, lambda *a: remote.remote(*a))
            pending = []
            if on_update:
                on_update(status)
            waiting = list(refs)
            while waiting:
                ready, waiting = ray.wait(waiting, num_returns=1)
                c, spec = refs[ready[0]]
                try:
                    _finish(status[c.name], ray.get(ready[0]))
                except Exception as exc:  # noqa: BLE001 - RayTaskError / WorkerCrashedError: retried
                    if _failed(status[c.name], exc, retries):
                        pending.append((c, spec))
                if on_update:
                    on_update(status)
    finally:
        if started:
            ray.shutdown()
