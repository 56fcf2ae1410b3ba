"""Running the cells of a grid: locally (a process pool) or as Ray tasks, restartably.

A cell is finished when its directory holds ``metrics.json`` and a ``cell.json`` with the
cell's hash (``metrics.json`` is written last and atomically, so a worker killed mid-run
leaves an unfinished cell, never a half-written result). Finished cells are skipped; a cell
that raises or whose worker dies is retried up to ``retries`` times.

Every cell runs through :func:`run_cell` ``(kind, spec, out_dir)``, which looks the kind's
run function up in :mod:`rfwm.experiments.sweep.kinds` in the worker process.
"""

from __future__ import annotations

import contextlib
import json
import os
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


OWNER = "running.json"  # pid of the process running the cell, removed when it ends


def _process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (``/proc/<pid>/stat`` field 22), None if it is gone
    (a killed process that is not reaped yet, a zombie, is gone too)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    if len(fields) < 20 or fields[0] in ("Z", "X"):
        return None
    return fields[19]


def claim_owner(path: Path) -> None:
    """Record this process as the owner of ``path`` (``{"pid", "start"}``, atomically)."""
    save_json(path, {"pid": os.getpid(), "start": _process_start(os.getpid())})


def live_owner(d: Path, name: str = OWNER) -> int | None:
    """The pid of a live process other than this one recorded in ``d/name``, or None."""
    try:
        owner = json.loads((d / name).read_text())
        pid, start = int(owner["pid"]), owner.get("start")
    except (OSError, ValueError, KeyError, TypeError):
        return None
    alive = _process_start(pid)
    if pid == os.getpid() or alive is None or (start is not None and alive != start):
        return None
    return pid


def run_cell(kind: str, spec, out_dir: str) -> dict:
    """One cell: the kind's run function into ``out_dir`` (or the file the kind names in
    it), then ``metrics.json`` if the run did not write it. A failure's traceback goes to
    ``out_dir/error.log``. ``out_dir/running.json`` names the running process meanwhile.
    Returns the metrics as written."""
    d = Path(out_dir)
    k = KINDS[kind]
    claim_owner(d / OWNER)
    try:
        _, run = resolve(kind)
        metrics = run(spec, d / k.output if k.output else d)
    except BaseException:
        (d / "error.log").write_text(traceback.format_exc())
        (d / OWNER).unlink(missing_ok=True)
        raise
    (d / OWNER).unlink(missing_ok=True)
    if not (d / "metrics.json").exists():
        save_json(
            d / "metrics.json", {"kind": kind, **{m: v for m, v in (metrics or {}).items() if not m.startswith("_")}}
        )
    return json.loads((d / "metrics.json").read_text())


def finished_metrics(cell: Cell, root: Path) -> dict | None:
    """The metrics of a finished cell (same hash in ``cell.json``, a readable ``metrics.json``
    object); None for a cell to run (again), an unreadable result included."""
    d = cell.directory(root)
    try:
        meta = json.loads((d / "cell.json").read_text())
        metrics = json.loads((d / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    ok = isinstance(meta, dict) and meta.get("hash") == cell.hash and isinstance(metrics, dict)
    return metrics if ok else None


def is_finished(cell: Cell, root: Path) -> bool:
    return finished_metrics(cell, root) is not None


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
    owner = live_owner(d)
    if owner is not None:
        raise InputError(f"{d}: expected a cell no process is running, got one run by process {owner}; stop it or wait")
    (d / OWNER).unlink(missing_ok=True)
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
        metrics = finished_metrics(c, root)
        if metrics is not None:
            status[c.name].state = "skipped"
            status[c.name].metrics = metrics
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


def _watch_parent(parent: int) -> None:
    """Worker start-up: die with the sweep. SIGINT is left to the parent (which stops the
    workers itself); the kernel kills the worker when its parent dies (Linux
    ``PR_SET_PDEATHSIG``), and a thread checks for a new parent elsewhere."""
    import signal
    import threading
    import time

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _stop_pool(pool) -> None:
    """Stop a process pool now: queued cells cancelled, running workers killed."""
    processes = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.kill()
    for p in processes:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.join(timeout=5)


def _run_local(todo, root, workers, address, retries, status, on_update) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: no forked PyBullet/torch state
    pending = list(todo)
    while pending:
        pool = ProcessPoolExecutor(
            max_workers=min(workers, len(pending)), mp_context=ctx, initializer=_watch_parent, initargs=(os.getpid(),)
        )
        try:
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
        except BaseException:
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)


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
