"""Interrupted runs: Ctrl-C (SIGINT) exits with status 130 and one line, kill -9 leaves no
partial file and no orphan process, and a rerun continues (collected episodes kept, a C-JEPA
training resumed from its checkpoint, finished sweep cells skipped). Also: a run of four laps
records a completed run.

The commands run as real processes (``python -m rfwm.cli.main``) with tiny step counts.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

RFWM = [sys.executable, "-m", "rfwm.cli.main"]
SPACING = ("--spacing", 2.0)  # the coarsest channel atlas: quick to ray trace once


def _start(*args, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [*RFWM, *map(str, args)], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for(condition, proc: subprocess.Popen, timeout: float = 900.0) -> None:
    t0 = time.monotonic()
    while not condition():
        if proc.poll() is not None:
            pytest.fail(f"ended before the interrupt (status {proc.returncode})")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail("the run never reached the point to interrupt")
        time.sleep(0.2)


def _partial_files(d: Path) -> list[Path]:
    """Temporary files of writers that are gone (``.<name>.<pid>.*.tmp*``)."""
    return [p for p in d.rglob(".*.tmp*")] if d.exists() else []


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").exists() and Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


def _descendants(pid: int) -> list[int]:
    import psutil

    return [p.pid for p in psutil.Process(pid).children(recursive=True)]


def test_four_laps_record_a_completed_run():
    """The env reports lap completion as the fraction of all laps; four finished laps are 1.0."""
    from rfwm.experiments.loop import _after_step, _metrics, _Tally

    tally, rows = _Tally(), {"reward": [], "action": [], "lap_completion": []}
    for t, frac in enumerate((0.25, 0.5, 0.75, 1.0)):
        _after_step(t, 1.0, False, {"lap_completion": frac}, np.zeros(2), 4, rows, tally)
    trace = {"reward": np.ones(4), "delivered": np.zeros(4)}
    m = _metrics(trace, tally, {"lap_completion": 1.0}, 4, 64, "ideal")
    assert m["lap_completion"] == 1.0 and m["completion_time_s"] == pytest.approx(4 * 0.035)


class _Stderr:
    """The stderr of a running process, read by a thread (so a test can wait for a line)."""

    def __init__(self, proc: subprocess.Popen):
        import threading

        self.text = ""
        self.thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self.thread.start()

    def _read(self, proc):
        for chunk in iter(lambda: proc.stderr.read(1), ""):
            self.text += chunk

    def last_line(self) -> str:
        self.thread.join(timeout=30)
        lines = [line for line in self.text.replace("\r", "\n").splitlines() if line.strip()]
        return lines[-1] if lines else ""


@pytest.mark.slow
def test_sigint_closed_loop_exits_130_and_writes_nothing(tmp_path):
    out = tmp_path / "run"
    args = ("closed-loop", "--scenario", "E1", "--laps", 50, "--max-steps", 100000, *SPACING, "-o", out)
    proc = _start(*args, cwd=tmp_path)  # 50 laps: still running whenever the interrupt comes
    err = _Stderr(proc)
    _wait_for(lambda: "closed loop E1" in err.text, proc)  # the step bar: the loop is running
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    assert proc.returncode == 130, err.text[-2000:]
    assert err.last_line().startswith("interrupted"), err.text[-500:]
    assert not out.exists()


@pytest.mark.slow
def test_collect_killed_then_resumed(tmp_path):
    out = tmp_path / "data"
    args = ("collect", "--scenario", "E1", "--controller", "pid", "--episodes", 3, "--max-steps", 15, *SPACING)
    args += ("-o", out)
    proc = _start(*args, cwd=tmp_path)
    _wait_for(lambda: (out / "episode_0000.npz").exists(), proc)
    proc.kill()
    proc.wait()
    first = (out / "episode_0000.npz").stat().st_mtime_ns
    json.loads((out / "index.json").read_text())  # complete, as every file written
    res = subprocess.run([*RFWM, *map(str, args)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    assert sorted(p.name for p in out.glob("episode_*.npz")) == [f"episode_{i:04d}.npz" for i in range(3)]
    assert (out / "episode_0000.npz").stat().st_mtime_ns == first  # kept, not collected again
    assert not _partial_files(out)


@pytest.mark.slow
def test_sigint_train_cjepa_keeps_the_checkpoint_and_resumes(tmp_path):
    data = tmp_path / "data"
    collect = ("collect", "--controller", "pid-eps", "--episodes", 1, "--max-steps", 60, *SPACING, "-o", data)
    res = subprocess.run([*RFWM, *map(str, collect)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    model = tmp_path / "m.pt"
    common = ("--data", data, "-o", model, "--prefill", 0, "--batch", 2, "--seq", 4, "--checkpoint-every", 1, *SPACING)
    proc = _start("train-cjepa", *common, "--updates", 100000, "--collect-every", 100000, cwd=tmp_path)
    err = _Stderr(proc)
    _wait_for(lambda: (tmp_path / "m.ckpt.pt").exists(), proc, timeout=400)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=300)
    assert proc.returncode == 130, err.text[-2000:]
    last = err.last_line()
    assert last.startswith("interrupted") and "--resume" in last, last
    assert not model.exists() and (tmp_path / "m.ckpt.pt").exists()
    res = subprocess.run(
        [*RFWM, "train-cjepa", *map(str, common), "--updates", "3", "--collect-every", "100000", "--resume"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "resumed at update" in res.stdout and model.exists()


def _sweep_grid(tmp_path: Path, max_steps: int, laps: int = 1) -> Path:
    grid = tmp_path / "grid.toml"
    grid.write_text(
        f'[fixed]\nmax_steps = {max_steps}\nlaps = {laps}\ncontroller = "pid"\nspacing = 2.0\n[axes]\nseed = [0, 1]\n'
    )
    return grid


@pytest.mark.slow
def test_sweep_killed_leaves_no_orphans_and_rerun_finishes(tmp_path):
    grid, out = _sweep_grid(tmp_path, 40), tmp_path / "sweep"
    proc = _start("sweep", grid, "-o", out, "--workers", 2, cwd=tmp_path)
    _wait_for(lambda: any(out.glob("*/running.json")), proc)
    workers = _descendants(proc.pid)
    assert workers
    proc.kill()
    proc.wait()
    t0 = time.monotonic()
    while any(_alive(w) for w in workers) and time.monotonic() - t0 < 20:
        time.sleep(0.2)
    assert not [w for w in workers if _alive(w)], "workers outlived the sweep"
    res = subprocess.run(
        [*RFWM, "sweep", grid, "-o", out, "--workers", "2"], cwd=tmp_path, capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert all(json.loads(p.read_text()) for p in out.glob("*/metrics.json")) and len(list(out.glob("*/metrics.json")))
    assert not list(out.glob("*/running.json")) and not _partial_files(out)


@pytest.mark.slow
def test_sigint_sweep_stops_its_workers(tmp_path):
    grid, out = _sweep_grid(tmp_path, 100000, laps=50), tmp_path / "sweep"  # cells still running at the interrupt
    proc = _start("sweep", grid, "-o", out, "--workers", 2, cwd=tmp_path)
    err = _Stderr(proc)
    _wait_for(lambda: any(out.glob("*/running.json")), proc)
    workers = _descendants(proc.pid)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    assert proc.returncode == 130, err.text[-2000:]
    assert err.last_line().startswith("interrupted"), err.text[-500:]
    time.sleep(1.0)
    assert not [w for w in workers if _alive(w)], "workers outlived the sweep"
    assert not list(out.glob("*/metrics.json"))
