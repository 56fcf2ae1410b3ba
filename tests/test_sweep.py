"""``rfwm sweep``: grid files, the local engine and a local Ray instance giving identical
metrics, restarts after a killed sweep without duplicated or lost cells, retries of a
failing cell, and concurrent builds of the same channel atlas."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from rfwm.cli.main import main
from rfwm.cli.sweep import grid_kinds
from rfwm.infra.errors import InputError
from rfwm.experiments.sweep.grid import load_grid

TIMING = {"wall_s", "realtime_factor", "overlap"}


def write_grid(path: Path, fixed: str, axes: str) -> Path:
    path.write_text(f'kind = "closed-loop"\n[fixed]\n{fixed}\n[axes]\n{axes}\n')
    return path


def cell_metrics(out: Path) -> dict:
    return {d.name: {k: v for k, v in json.loads((d / "metrics.json").read_text()).items() if k not in TIMING}
            for d in sorted(out.iterdir()) if (d / "metrics.json").exists()}


def test_grid_cells_and_errors(tmp_path):
    g = load_grid(write_grid(tmp_path / "g.toml", "max_steps = 30\nrepr = \"pi\"",
                             'scenario = ["E1", "E3"]\nseed = [0, 1, 2]'), grid_kinds())
    cells = g.cells()
    assert [c.name for c in cells][:2] == ["scenario=E1,seed=0", "scenario=E1,seed=1"] and len(cells) == 6
    assert cells[0].config == {"max_steps": 30, "repr": "pi", "scenario": "E1", "seed": 0}
    assert len({c.hash for c in cells}) == 6
    again = load_grid(tmp_path / "g.toml", grid_kinds()).cells()
    assert [c.hash for c in again] == [c.hash for c in cells]          # stable across loads
    bad = {"unknown option": ("colour = 1", 'seed = [0]'),
           "must be a non-empty list": ("", "seed = 3"),
           "repeats a value": ("", "seed = [1, 1]"),
           "both fixed and an axis": ("seed = 1", "seed = [0]")}
    for msg, (fixed, axes) in bad.items():
        with pytest.raises(InputError, match=msg):
            load_grid(write_grid(tmp_path / "b.toml", fixed, axes), grid_kinds())
    (tmp_path / "c.toml").write_text("kind = [")
    with pytest.raises(InputError, match="not a TOML grid file"):
        load_grid(tmp_path / "c.toml", grid_kinds())
    res = CliRunner().invoke(main, ["sweep", str(tmp_path / "none.toml"), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "no such grid file" in res.output
    res = CliRunner().invoke(main, ["sweep", str(tmp_path / "g.toml"), "-o", str(tmp_path / "o"), "--workers", "0"])
    assert res.exit_code == 2 and "--workers must be >= 1" in res.output
    write_grid(tmp_path / "l.toml", "max_steps = 5\nspacing = 0.4", 'controller = ["pid"]')
    res = CliRunner().invoke(main, ["sweep", str(tmp_path / "l.toml"), "-o", str(tmp_path / "o"), "--address", "auto"])
    assert res.exit_code == 2 and "--engine ray" in res.output


def test_default_workers_follow_the_affinity_set(tmp_path, monkeypatch):
    """Without --workers a sweep uses the CPUs the process may run on, not the machine's count."""
    import os

    import rfwm.infra.cpus as cpus
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 3, 5}, raising=False)
    assert cpus.usable_cpus() == 3
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(), raising=False)
    assert cpus.usable_cpus() == 1

    def no_affinity(pid):
        raise OSError("not supported")
    monkeypatch.setattr(os, "sched_getaffinity", no_affinity, raising=False)
    assert cpus.usable_cpus() == (os.cpu_count() or 1)
    monkeypatch.setattr(cpus, "usable_cpus", lambda: 3)
    write_grid(tmp_path / "l.toml", "max_steps = 5\nspacing = 0.4", 'controller = ["pid"]')
    res = CliRunner().invoke(main, ["sweep", str(tmp_path / "l.toml"), "-o", str(tmp_path / "o"), "--retries", "-1"])
    assert res.exit_code == 2 and "got 3, -1" in res.output     # the resolved default, before any cell runs


@pytest.mark.slow
def test_local_engine_then_ray_identical_and_rerun_skips(cache, tmp_path):
    grid = write_grid(tmp_path / "g.toml", "max_steps = 25\nspacing = 0.4",
                      'controller = ["pid", "always"]\nseed = [0, 1]')
    local = tmp_path / "local"
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(local), "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert "4 cells: 4 run, 0 already finished, 0 failed" in res.output
    first = cell_metrics(local)
    assert len(first) == 4 and all(m["steps"] == 25 for m in first.values())
    stamps = {d.name: (d / "metrics.json").stat().st_mtime_ns for d in local.iterdir() if d.is_dir()}
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(local), "--workers", "2"])
    assert res.exit_code == 0 and "0 run, 4 already finished" in res.output
    assert stamps == {d.name: (d / "metrics.json").stat().st_mtime_ns for d in local.iterdir() if d.is_dir()}
    summary = json.loads((local / "sweep.json").read_text())
    assert {c["state"] for c in summary["cells"]} == {"skipped"}
    rep = CliRunner().invoke(main, ["report", str(local), "-o", str(tmp_path / "rep")])
    assert rep.exit_code == 0 and "E1 overall performance" in rep.output
    ray_out = tmp_path / "ray"
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(ray_out), "--engine", "ray", "--workers", "2"])
    assert res.exit_code == 0, res.output
    assert cell_metrics(ray_out) == first                               # same seeds, same metrics


@pytest.mark.slow
def test_failing_cell_is_retried_then_reported(cache, tmp_path):
    grid = write_grid(tmp_path / "g.toml", 'max_steps = 10\nspacing = 0.4\ncontroller = "pid"',
                      "losses = [0, -1]")
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(tmp_path / "o"), "--workers", "1", "--retries", "2"])
    assert res.exit_code == 1
    cells = {c["name"]: c for c in json.loads((tmp_path / "o" / "sweep.json").read_text())["cells"]}
    assert cells["losses=0"]["state"] == "done" and cells["losses=-1"]["state"] == "failed"
    assert cells["losses=-1"]["attempts"] == 3 and "InputError" in cells["losses=-1"]["error"]


@pytest.mark.slow
def test_killed_sweep_resumes_without_duplicates_or_losses(cache, tmp_path):
    grid = write_grid(tmp_path / "g.toml", "max_steps = 120\nspacing = 0.4\ncontroller = \"pid\"",
                      "seed = [0, 1, 2, 3]")
    out = tmp_path / "o"
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "rfwm.cli.main", "sweep", str(grid), "-o", str(out), "--workers", "1"]
    proc = subprocess.Popen(cmd, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=Path(__file__).resolve().parent.parent)
    deadline = time.time() + 240
    while time.time() < deadline and not any(out.glob("*/metrics.json")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)                                  # the driver and its worker, mid-grid
    proc.wait()
    finished = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("*/metrics.json")}
    assert 1 <= len(finished) < 4
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(out), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert f"{4 - len(finished)} run, {len(finished)} already finished" in res.output
    dirs = sorted(d.name for d in out.iterdir() if d.is_dir())
    assert dirs == [f"seed={s}" for s in range(4)]
    for name, stamp in finished.items():                                 # finished cells were not rerun
        assert (out / name / "metrics.json").stat().st_mtime_ns == stamp
    for s, m in cell_metrics(out).items():
        assert m["steps"] == 120 and m["seed"] == int(s.split("=")[1])


@pytest.mark.slow
def test_concurrent_atlas_builds_share_one_valid_cache(tmp_path):
    code = ("import sys\nfrom rfwm.sim_bridge.radio.atlas import GridConfig, get_atlas\nfrom rfwm.experiments.scenarios import get_scenario\n"
            "sc = get_scenario('E1')\natlas, built = get_atlas(sc.scene, sc.radio, None, GridConfig(spacing=0.6))\n"
            "print(built, atlas.node_pos.shape[0])\n")
    env = dict(os.environ, RFWM_CACHE_DIR=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-500:] for o in outs]
    nodes = {o[0].split()[-1] for o in outs}
    assert len(nodes) == 1
    files = [f for f in (tmp_path / "cache").rglob("*") if f.is_file()]
    assert not [f for f in files if ".tmp" in f.name], files            # no temporary file left behind
    again = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and again.stdout.split()[0] == "False"  # the cached atlas loads as is


def test_train_wjepa_cells(tmp_path, monkeypatch):
    from test_wjepa import synthetic_episode_files
    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path / "cache"))
    data, lat = synthetic_episode_files(tmp_path, n=3)
    grid = tmp_path / "w.toml"
    grid.write_text(f'kind = "train-wjepa"\n[fixed]\ndata = "{data}"\nlatents = "{lat}"\nepochs = 1\n'
                    'window_length = 20\ndim = 3\npixels = 6\nval_episodes = 1\ncondition = false\n'
                    '[axes]\nrepr = ["csi", "pi"]\nseed = [1]\n')
    out = tmp_path / "o"
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(out), "--workers", "1"])
    assert res.exit_code == 0, res.output
    for name in ("repr=csi,seed=1", "repr=pi,seed=1"):
        m = json.loads((out / name / "metrics.json").read_text())
        assert m["kind"] == "train-wjepa" and len(m["val_L_P"]["wjepa"]) == 5
        assert m["params"]["conditioned"] is False and (out / name / "wjepa.pt").exists()
    csv = (out / "cells.csv").read_text().splitlines()
    assert csv[0].startswith("repr,seed,state") and len(csv) == 3 and ",done," in csv[1]
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(out), "--workers", "1"])
    assert res.exit_code == 0 and "0 run, 2 already finished" in res.output
    bad = tmp_path / "b.toml"
    bad.write_text(grid.read_text().replace('repr = ["csi", "pi"]', 'repr = ["spectrogram"]\nsegment_length = [128]'))
    res = CliRunner().invoke(main, ["sweep", str(bad), "-o", str(tmp_path / "b"), "--workers", "1", "--retries", "0"])
    assert res.exit_code == 1
    cell = json.loads((tmp_path / "b" / "sweep.json").read_text())["cells"][0]
    assert cell["state"] == "failed" and "segment" in cell["error"].lower(), cell
    (tmp_path / "u.toml").write_text('kind = "train-wjepa"\n[axes]\nmax_steps = [1]\n')
    with pytest.raises(InputError, match="unknown option"):        # a closed-loop option in a training grid
        load_grid(tmp_path / "u.toml", grid_kinds())


@pytest.mark.parametrize("workers,engine,one_thread", [("1", "local", False), ("2", "local", True),
                                                        ("1", "ray", True)])
def test_parallel_cells_run_without_the_background_thread(tmp_path, monkeypatch, workers, engine, one_thread):
    """Several cells at once already keep the CPUs busy: their proposed controllers run
    without the overlapped imagination thread (``--no-overlap``); one local cell keeps it."""
    import rfwm.cli.closed_loop
    import rfwm.cli.sweep
    import rfwm.experiments.sweep.engine
    seen = []
    monkeypatch.setattr(rfwm.cli.sweep, "prebuild_caches", lambda cells, progress=True: 0)
    monkeypatch.setattr(rfwm.experiments.sweep.engine, "run_grid", lambda cells, root, runner, *a: seen.append(runner) or
                        {c.name: rfwm.experiments.sweep.engine.CellStatus(c.name, state="done") for c in cells})
    grid = write_grid(tmp_path / "g.toml", "max_steps = 5", "seed = [0]")
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(tmp_path / "o"), "--workers", workers,
                                    "--engine", engine])
    assert res.exit_code == 0, res.output
    assert seen == [rfwm.cli.sweep.run_cell_one_thread if one_thread else rfwm.cli.sweep.run_cell]
    calls = []
    monkeypatch.setattr(rfwm.cli.closed_loop, "execute_closed_loop", lambda spec, out, progress=True, overlap=True:
                        calls.append(overlap) or {})
    rfwm.cli.sweep.run_cell({"seed": 0}, str(tmp_path / "c"))
    rfwm.cli.sweep.run_cell_one_thread({"seed": 0}, str(tmp_path / "c"))
    assert calls == [True, False]
