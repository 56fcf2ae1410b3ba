"""``rfwm sweep``: grid files, validation of every cell before the first runs, unique cell
folders, the local engine and a local Ray instance giving identical metrics, restarts after a
killed sweep without duplicated or lost cells, retries of a failing cell, concurrent builds of
the same channel atlas, training cells, and the study commands that write and run a grid."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tomllib
from click.testing import CliRunner

import rfwm.cli.sweep
from rfwm.cli.studies import sweep_resilience_cmd, sweep_wjepa_cmd
from rfwm.cli.sweep import sweep_cmd
from rfwm.cli.transfer import transfer_study_cmd
from rfwm.experiments.sweep.grid import Cell, config_hash, load_grid, unique_names
from rfwm.experiments.sweep.kinds import KINDS, resolve
from rfwm.experiments.sweep.run import plan_sweep
from rfwm.infra.errors import InputError

TIMING = {"wall_s", "realtime_factor", "overlap"}


def write_grid(path: Path, fixed: str, axes: str, kind: str = "closed-loop") -> Path:
    path.write_text(f'kind = "{kind}"\n[fixed]\n{fixed}\n[axes]\n{axes}\n')
    return path


def sweep(*args):
    return CliRunner().invoke(sweep_cmd, [str(a) for a in args])


def cell_metrics(out: Path) -> dict:
    return {
        d.name: {k: v for k, v in json.loads((d / "metrics.json").read_text()).items() if k not in TIMING}
        for d in sorted(out.iterdir())
        if (d / "metrics.json").exists()
    }


def test_kind_registry():
    from rfwm.experiments.cjepa import TrainCJEPASpec, train_cjepa
    from rfwm.experiments.closed_loop import ClosedLoopSpec, run_closed_loop
    from rfwm.experiments.wjepa import TrainWJEPASpec, train_wjepa

    assert resolve("closed-loop") == (ClosedLoopSpec, run_closed_loop)
    assert resolve("train-wjepa") == (TrainWJEPASpec, train_wjepa)
    assert resolve("train-cjepa") == (TrainCJEPASpec, train_cjepa)
    assert set(KINDS) == {"closed-loop", "train-wjepa", "train-cjepa"}
    with pytest.raises(InputError, match="kind must be one of"):
        resolve("drive")


def test_grid_cells_and_errors(tmp_path):
    g = load_grid(
        write_grid(tmp_path / "g.toml", 'max_steps = 30\nrepr = "pi"', 'scenario = ["E1", "E3"]\nseed = [0, 1, 2]')
    )
    cells = g.cells()
    assert [c.name for c in cells][:2] == ["scenario=E1,seed=0", "scenario=E1,seed=1"] and len(cells) == 6
    assert cells[0].config == {"max_steps": 30, "repr": "pi", "scenario": "E1", "seed": 0}
    assert len({c.hash for c in cells}) == 6
    again = load_grid(tmp_path / "g.toml").cells()
    assert [c.hash for c in again] == [c.hash for c in cells]  # stable across loads
    bad = {
        "unknown option": ("colour = 1", "seed = [0]"),
        "must be a non-empty list": ("", "seed = 3"),
        "repeats a value": ("", "seed = [1, 1]"),
        "both fixed and an axis": ("seed = 1", "seed = [0]"),
    }
    for msg, (fixed, axes) in bad.items():
        with pytest.raises(InputError, match=msg):
            load_grid(write_grid(tmp_path / "b.toml", fixed, axes))
    (tmp_path / "c.toml").write_text("kind = [")
    with pytest.raises(InputError, match="not a TOML grid file"):
        load_grid(tmp_path / "c.toml")
    (tmp_path / "k.toml").write_text('kind = "drive"\n[axes]\nseed = [0]\n')
    with pytest.raises(InputError, match="kind must be one of closed-loop, train-wjepa, train-cjepa"):
        load_grid(tmp_path / "k.toml")
    (tmp_path / "s.toml").write_text('study = "e9"\n[axes]\nseed = [0]\n')
    with pytest.raises(InputError, match="study must be one of"):
        load_grid(tmp_path / "s.toml")
    res = sweep(tmp_path / "none.toml", "-o", tmp_path / "o")
    assert res.exit_code == 2 and "no such grid file" in res.output
    res = sweep(tmp_path / "g.toml", "-o", tmp_path / "o", "--workers", "0")
    assert res.exit_code == 2 and "--workers must be >= 1" in res.output
    write_grid(tmp_path / "l.toml", "max_steps = 5\nspacing = 0.4", 'controller = ["pid"]')
    res = sweep(tmp_path / "l.toml", "-o", tmp_path / "o", "--address", "auto")
    assert res.exit_code == 2 and "--engine ray" in res.output


def test_every_cell_is_validated_before_the_first_runs(tmp_path, monkeypatch):
    """A bad value in any cell fails the whole grid up front, naming the grid file, the cell
    and the key; no cell directory is made and no run starts."""
    import rfwm.experiments.sweep.run as run_mod

    monkeypatch.setattr(run_mod, "run_grid", lambda *a, **k: pytest.fail("a cell ran"))
    grid = write_grid(tmp_path / "g.toml", "spacing = 0.4", "max_steps = [30, 0]")
    res = sweep(grid, "-o", tmp_path / "o")
    assert res.exit_code == 2
    assert f"{grid}: cell max_steps=0: max_steps must be >= 1, got 0" in res.output, res.output
    assert not (tmp_path / "o").exists()
    grid = write_grid(tmp_path / "t.toml", "max_steps = 30", 'controller = ["pid", "bogus"]')
    res = sweep(grid, "-o", tmp_path / "o")
    assert res.exit_code == 2 and "controller=bogus" in res.output and "controller must be one of" in res.output
    grid = write_grid(
        tmp_path / "w.toml",
        'data = "d"\nlatents = "l"\nrepr = "spectrogram"\nwindow_length = 20',
        "segment_length = [8, 128]",
        kind="train-wjepa",
    )
    res = sweep(grid, "-o", tmp_path / "o")  # a combination the field bounds cannot judge
    assert res.exit_code == 2 and "cell segment_length=128" in res.output and "exceeds the window" in res.output
    (tmp_path / "x.toml").write_text('kind = "closed-loop"\n[axes]\nseed = [0, "one"]\n')
    res = sweep(tmp_path / "x.toml", "-o", tmp_path / "o")
    assert res.exit_code == 2 and "seed must be int" in res.output and str(tmp_path / "x.toml") in res.output
    assert not (tmp_path / "o").exists()


def test_cell_folders_are_unique(tmp_path):
    """Values that clean to the same folder name (or differ only in case) get a hash suffix."""
    g = load_grid(
        write_grid(tmp_path / "g.toml", 'controller = "proposed"', 'wjepa = ["m/a.pt", "m_a.pt", "M_A.pt", "b.pt"]')
    )
    names = [c.name for c in g.cells()]
    assert len(set(n.lower() for n in names)) == 4
    hashes = {c.name: c.hash for c in g.cells()}
    assert names[3] == "wjepa=b.pt"
    for n in names[:3]:
        assert n.startswith("wjepa=") and n.endswith("-" + hashes[n][:8]), names
    cells = [Cell("a", {"x": 1}, config_hash("closed-loop", {"x": 1}))] * 2
    with pytest.raises(InputError, match="same values"):
        unique_names(cells, "g.toml")
    blocks = tmp_path / "b.toml"
    blocks.write_text(
        'kind = "closed-loop"\n[fixed]\nmax_steps = 5\n[axes]\nseed = [0, 1]\n'
        '[[blocks]]\nfolder = "e7"\nfixed = { scenario = "E7" }\naxes = { adapt = [false, true] }\n'
        '[[blocks]]\nfolder = "e8/noadapt"\nfixed = { scenario = "E8", adapt = false }\n'
    )
    cells = load_grid(blocks).cells()
    assert [c.name for c in cells] == [
        "e7/seed=0,adapt=False",
        "e7/seed=0,adapt=True",
        "e7/seed=1,adapt=False",
        "e7/seed=1,adapt=True",
        "e8/noadapt/seed=0",
        "e8/noadapt/seed=1",
    ]
    assert cells[4].config == {"max_steps": 5, "scenario": "E8", "adapt": False, "seed": 0}
    blocks.write_text('[axes]\nseed = [0]\n[[blocks]]\nfolder = "../out"\n')
    with pytest.raises(InputError, match="relative path inside the sweep directory"):
        load_grid(blocks)
    blocks.write_text(
        "[axes]\nseed = [0, 1]\nratio = [0.5, 1.0]\n"
        '[[blocks]]\nname = "e8/r{ratio:g} s{seed}"\n[[blocks]]\nname = "e9/{seed}"\n'
    )
    names = [c.name for c in load_grid(blocks).cells()]  # name templates: the cell's values, cleaned
    assert names[:4] == ["e8/r0.5_s0", "e8/r1_s0", "e8/r0.5_s1", "e8/r1_s1"]
    assert names[4].startswith("e9/0-") and names[5].startswith("e9/0-")  # same name twice: hashed
    blocks.write_text('name = "{colour}"\n[axes]\nseed = [0]\n')
    with pytest.raises(InputError, match="placeholders are the cell's keys: seed"):
        load_grid(blocks)


@pytest.mark.parametrize(
    "name", sorted(p.name for p in (Path(__file__).resolve().parent.parent / "benchmarks" / "grids").glob("*.toml"))
)
def test_shipped_grids_are_valid(name):
    from rfwm.experiments.sweep.run import build_spec
    from rfwm.experiments.sweep.studies import STUDIES

    grid = load_grid(Path(__file__).resolve().parent.parent / "benchmarks" / "grids" / name)
    spec_cls, _ = resolve(grid.kind)
    cells = grid.cells()
    assert len({c.name for c in cells}) == len(cells) >= 6
    for c in cells:
        build_spec(spec_cls, c.config, grid.source, c.name, KINDS[grid.kind].checks)
    if grid.study is not None:
        build_spec(STUDIES[grid.study].options, grid.study_options, grid.source)


def test_relative_paths_resolve_against_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "grids").mkdir()
    grid = write_grid(tmp_path / "grids" / "g.toml", 'controller = "always"\ncjepa = "models/c.pt"', "seed = [0]")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    ((cell, spec),) = plan_sweep(grid).tasks
    assert spec.cjepa == work / "models" / "c.pt" and cell.config["cjepa"] == "models/c.pt"


def test_default_workers_follow_the_affinity_set(tmp_path, monkeypatch):
    """Without --workers a sweep uses the CPUs the process may run on, not the machine's count."""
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
    res = sweep(tmp_path / "l.toml", "-o", tmp_path / "o", "--retries", "-1")
    assert res.exit_code == 2 and "got 3, -1" in res.output  # the resolved default, before any cell runs


@pytest.mark.slow
def test_local_engine_then_ray_identical_and_rerun_skips(cache, tmp_path):
    from rfwm.cli.closed_loop import report_cmd

    grid = write_grid(
        tmp_path / "g.toml", "max_steps = 25\nspacing = 0.4", 'controller = ["pid", "always"]\nseed = [0, 1]'
    )
    local = tmp_path / "local"
    res = sweep(grid, "-o", local, "--workers", "2")
    assert res.exit_code == 0, res.output
    assert "4 cells: 4 run, 0 already finished, 0 failed" in res.output
    first = cell_metrics(local)
    assert len(first) == 4 and all(m["steps"] == 25 for m in first.values())
    stamps = {d.name: (d / "metrics.json").stat().st_mtime_ns for d in local.iterdir() if d.is_dir()}
    res = sweep(grid, "-o", local, "--workers", "2")
    assert res.exit_code == 0 and "0 run, 4 already finished" in res.output
    assert stamps == {d.name: (d / "metrics.json").stat().st_mtime_ns for d in local.iterdir() if d.is_dir()}
    summary = json.loads((local / "sweep.json").read_text())
    assert {c["state"] for c in summary["cells"]} == {"skipped"}
    rep = CliRunner().invoke(report_cmd, [str(local), "-o", str(tmp_path / "rep")])
    assert rep.exit_code == 0 and "E1 overall performance" in rep.output
    ray_out = tmp_path / "ray"
    res = sweep(grid, "-o", ray_out, "--engine", "ray", "--workers", "2")
    assert res.exit_code == 0, res.output
    assert cell_metrics(ray_out) == first  # same seeds, same metrics


def test_only_runs_the_matching_cells_and_the_rest_resume_later(cache, tmp_path):
    grid = write_grid(tmp_path / "g.toml", 'max_steps = 10\nspacing = 0.4\ncontroller = "pid"', "seed = [0, 1, 2]")
    out = tmp_path / "o"
    res = sweep(grid, "-o", out, "--workers", "1", "--only", "seed=1")
    assert res.exit_code == 0, res.output
    assert "1 cells: 1 run, 0 already finished" in res.output
    assert sorted(cell_metrics(out)) == ["seed=1"]
    res = sweep(grid, "-o", out, "--workers", "1", "--only", "seed=[02]")
    assert res.exit_code == 0 and "2 cells: 2 run" in res.output, res.output
    res = sweep(grid, "-o", out, "--workers", "1")
    assert res.exit_code == 0 and "3 cells: 0 run, 3 already finished" in res.output, res.output
    bad = sweep(grid, "-o", tmp_path / "o2", "--only", "seed=9")
    assert bad.exit_code == 2 and "--only: expected a pattern matching cells" in bad.output
    assert "got 'seed=9' matching none" in bad.output and not (tmp_path / "o2").exists()


@pytest.mark.slow
def test_failing_cell_is_retried_then_reported(cache, tmp_path):
    grid = write_grid(
        tmp_path / "g.toml",
        f'max_steps = 10\nspacing = 0.4\ncjepa = "{tmp_path / "missing.pt"}"',
        'controller = ["pid", "always"]',
    )  # pid needs no C-JEPA; always fails to load it
    res = sweep(grid, "-o", tmp_path / "o", "--workers", "1", "--retries", "2")
    assert res.exit_code == 1
    cells = {c["name"]: c for c in json.loads((tmp_path / "o" / "sweep.json").read_text())["cells"]}
    assert cells["controller=pid"]["state"] == "done" and cells["controller=always"]["state"] == "failed"
    assert cells["controller=always"]["attempts"] == 3 and "missing.pt" in cells["controller=always"]["error"]
    assert "Traceback" in (tmp_path / "o" / "controller=always" / "error.log").read_text()


@pytest.mark.slow
def test_killed_sweep_resumes_without_duplicates_or_losses(cache, tmp_path):
    grid = write_grid(tmp_path / "g.toml", 'max_steps = 120\nspacing = 0.4\ncontroller = "pid"', "seed = [0, 1, 2, 3]")
    out = tmp_path / "o"
    env = dict(os.environ)
    code = (
        "import sys\nfrom rfwm.cli.sweep import sweep_cmd\n"
        f"sweep_cmd.main([{str(grid)!r}, '-o', {str(out)!r}, '--workers', '1'])\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=tmp_path,
    )
    deadline = time.time() + 240
    while time.time() < deadline and not any(out.glob("*/metrics.json")):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver and its worker, mid-grid
    proc.wait()
    finished = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("*/metrics.json")}
    assert 1 <= len(finished) < 4
    res = sweep(grid, "-o", out, "--workers", "1")
    assert res.exit_code == 0, res.output
    assert f"{4 - len(finished)} run, {len(finished)} already finished" in res.output
    dirs = sorted(d.name for d in out.iterdir() if d.is_dir())
    assert dirs == [f"seed={s}" for s in range(4)]
    for name, stamp in finished.items():  # finished cells were not rerun
        assert (out / name / "metrics.json").stat().st_mtime_ns == stamp
    for s, m in cell_metrics(out).items():
        assert m["steps"] == 120 and m["seed"] == int(s.split("=")[1])


@pytest.mark.slow
def test_ray_cells_die_with_a_killed_driver(cache, tmp_path):
    """kill -9 of the sweep alone (not its process group): the Ray task running a cell, the
    raylet and the GCS of the local instance die with it, and the cell gets no result."""
    import psutil

    grid = write_grid(
        tmp_path / "g.toml", 'controller = "pid"\nlaps = 50\nmax_steps = 200000\nspacing = 2.0', "seed = [0]"
    )
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rfwm.cli.main",
            "sweep",
            str(grid),
            "-o",
            str(out),
            "--engine",
            "ray",
            "--workers",
            "1",
        ],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=tmp_path,
    )

    def ray_processes() -> list:
        found = []
        for p in psutil.Process(proc.pid).children(recursive=True):
            with contextlib.suppress(psutil.Error):
                line = " ".join(p.cmdline())
                if "ray::run_cell" in line or "raylet" in line or "gcs_server" in line:
                    found.append(p)
        return found

    deadline = time.time() + 300
    while time.time() < deadline and not any("run_cell" in " ".join(p.cmdline()) for p in ray_processes()):
        assert proc.poll() is None, "the sweep ended before its cell ran"
        time.sleep(0.5)
    time.sleep(3)  # the cell is driving its 50 laps
    running = ray_processes()
    names = " ".join(" ".join(p.cmdline()) for p in running)
    assert all(n in names for n in ("run_cell", "raylet", "gcs_server")), names
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 30
    while time.time() < deadline and any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in running):
        time.sleep(0.5)
    alive = [p.pid for p in running if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert not alive, f"still running 30 s after the driver was killed: {alive}"
    assert not list(out.glob("*/metrics.json"))


@pytest.mark.slow
def test_concurrent_atlas_builds_share_one_valid_cache(tmp_path):
    code = (
        "import sys\nfrom rfwm.sim_bridge.radio.atlas import GridConfig, get_atlas\nfrom rfwm.experiments.scenarios import get_scenario\n"
        "sc = get_scenario('E1')\natlas, built = get_atlas(sc.scene, sc.radio, None, GridConfig(spacing=0.6))\n"
        "print(built, atlas.node_pos.shape[0])\n"
    )
    env = dict(os.environ, RFWM_CACHE_DIR=str(tmp_path / "cache"))
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-500:] for o in outs]
    nodes = {o[0].split()[-1] for o in outs}
    assert len(nodes) == 1
    files = [f for f in (tmp_path / "cache").rglob("*") if f.is_file()]
    assert not [f for f in files if ".tmp" in f.name], files  # no temporary file left behind
    again = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and again.stdout.split()[0] == "False"  # the cached atlas loads as is


def test_train_wjepa_cells(tmp_path, monkeypatch):
    from test_wjepa import synthetic_episode_files

    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path / "cache"))
    data, lat = synthetic_episode_files(tmp_path, n=3)
    grid = tmp_path / "w.toml"
    grid.write_text(
        f'kind = "train-wjepa"\n[fixed]\ndata = "{data}"\nlatents = "{lat}"\nepochs = 1\n'
        "window_length = 20\ndim = 3\npixels = 6\nval_episodes = 1\ncondition = false\n"
        '[axes]\nrepr = ["csi", "pi"]\nseed = [1]\n'
    )
    out = tmp_path / "o"
    res = sweep(grid, "-o", out, "--workers", "1")
    assert res.exit_code == 0, res.output
    for name in ("repr=csi,seed=1", "repr=pi,seed=1"):
        m = json.loads((out / name / "metrics.json").read_text())
        assert m["kind"] == "train-wjepa" and len(m["val_L_P"]["wjepa"]) == 5
        assert m["params"]["conditioned"] is False and (out / name / "wjepa.pt").exists()
    csv = (out / "cells.csv").read_text().splitlines()
    assert csv[0].startswith("repr,seed,state") and len(csv) == 3 and ",done," in csv[1]
    res = sweep(grid, "-o", out, "--workers", "1")
    assert res.exit_code == 0 and "0 run, 2 already finished" in res.output
    bad = tmp_path / "b.toml"
    bad.write_text(grid.read_text().replace('repr = ["csi", "pi"]', 'repr = ["spectrogram"]\nsegment_length = [128]'))
    res = sweep(bad, "-o", tmp_path / "b", "--workers", "1", "--retries", "0")
    assert res.exit_code == 2 and "segment" in res.output.lower()  # refused before any cell runs
    assert not (tmp_path / "b").exists()
    (tmp_path / "u.toml").write_text('kind = "train-wjepa"\n[axes]\nmax_steps = [1]\n')
    with pytest.raises(InputError, match="unknown option"):  # a closed-loop option in a training grid
        load_grid(tmp_path / "u.toml")


@pytest.mark.parametrize("workers,engine,overlap", [("1", "local", True), ("2", "local", False), ("1", "ray", False)])
def test_parallel_cells_run_without_the_background_thread(tmp_path, monkeypatch, workers, engine, overlap):
    """Several cells at once already keep the CPUs busy: their proposed controllers run
    without the overlapped imagination thread (``overlap = false``) unless the grid sets it;
    one local cell keeps it."""
    import rfwm.experiments.sweep.engine as engine_mod
    import rfwm.experiments.sweep.run as run_mod

    seen = []
    monkeypatch.setattr(run_mod, "prebuild_atlases", lambda specs, on_message=None, atlas_progress=None: 0)
    monkeypatch.setattr(
        run_mod,
        "run_grid",
        lambda tasks, root, *a: (
            seen.extend(s.overlap for _, s in tasks)
            or {c.name: engine_mod.CellStatus(c.name, state="done", metrics={}) for c, _ in tasks}
        ),
    )
    grid = write_grid(tmp_path / "g.toml", "max_steps = 5", "seed = [0]")
    res = sweep(grid, "-o", tmp_path / "o", "--workers", workers, "--engine", engine)
    assert res.exit_code == 0, res.output
    assert seen == [overlap]
    write_grid(grid, "max_steps = 5\noverlap = true", "seed = [0]")
    res = sweep(grid, "-o", tmp_path / "o", "--workers", workers, "--engine", engine)
    assert res.exit_code == 0 and seen == [overlap, True]  # the grid's own setting wins


def test_study_commands_write_grids_with_absolute_paths(tmp_path, monkeypatch):
    """The study commands write OUTPUT/grid.toml with paths resolved against the working
    directory, and a study's checks run before the first cell."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    res = CliRunner().invoke(transfer_study_cmd, ["--data", "data", "-o", "out", "--seeds", "0,1", "--updates", "3"])
    assert res.exit_code == 2 and f"data {tmp_path / 'data'}: no episode_*.npz files" in res.output, res.output
    assert not (tmp_path / "out").exists()  # an invalid grid is not written
    np.savez(tmp_path / "data" / "episode_0000.npz", x=np.zeros(1))
    monkeypatch.setattr(rfwm.cli.sweep, "run_sweep_command", lambda *a, **k: {"study": {"rows": [], "summary": {}}})
    res = CliRunner().invoke(transfer_study_cmd, ["--data", "data", "-o", "out", "--seeds", "0,1", "--updates", "3"])
    assert res.exit_code == 0, res.output
    doc = tomllib.loads((tmp_path / "out" / "grid.toml").read_text())
    assert doc["kind"] == "train-cjepa" and doc["study"] == "transfer" and doc["axes"] == {"seed": [0, 1]}
    assert doc["fixed"]["data"] == [str(tmp_path / "data")] and doc["fixed"]["updates"] == 3
    assert [b["name"] for b in doc["blocks"]] == ["scratch_s{seed}", "pretrained_s{seed}"]
    assert Path(doc["blocks"][1]["fixed"]["init"]).is_absolute()
    res = CliRunner().invoke(sweep_resilience_cmd, ["-o", "r", "--scenarios", "E7,E9"])
    assert res.exit_code == 2 and "--scenarios must list E7 and/or E8" in res.output
    res = CliRunner().invoke(
        sweep_wjepa_cmd, ["--repr", "pi", "--param", "L", "--values", "8", "--data", "d", "--latents", "l", "-o", "w"]
    )
    assert res.exit_code == 2 and "--param L does not apply to --repr pi" in res.output


def test_sweep_wjepa_trains_and_evaluates_through_the_engine(tmp_path, monkeypatch):
    """``rfwm sweep-wjepa`` writes its study grid, trains one model per value in the engine's
    cells and evaluates them on the held-out laps (here: synthetic episodes)."""
    from test_wjepa import synthetic_episode_files

    import rfwm.experiments.wjepa as wjepa_mod

    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path / "cache"))
    data, lat = synthetic_episode_files(tmp_path / "train", n=4)
    held = synthetic_episode_files(tmp_path / "held", n=1, seed=50)
    calls = []
    monkeypatch.setattr(wjepa_mod, "collect_heldout", lambda *a, **k: calls.append(a) or held)
    out = tmp_path / "o"
    args = [
        "--repr",
        "pi",
        "--param",
        "m",
        "--values",
        "2,3",
        "--data",
        str(data),
        "--latents",
        str(lat),
        "--window-length",
        "20",
        "--pixels",
        "6",
        "--epochs",
        "1",
        "-o",
        str(out),
        "--workers",
        "1",
    ]
    res = CliRunner().invoke(sweep_wjepa_cmd, args)
    assert res.exit_code == 0, res.output
    grid = tomllib.loads((out / "grid.toml").read_text())
    assert grid["study"] == "wjepa" and grid["axes"] == {"dim": [2, 3]} and "dim" not in grid["fixed"]
    assert (out / "dim=2" / "wjepa.pt").exists() and (out / "dim=3" / "wjepa.pt").exists()
    study = json.loads((out / "sweep_pi_m.json").read_text())
    assert study["repr"] == "pi" and study["param"] == "m" and [r["value"] for r in study["rows"]] == [2, 3]
    assert all(r["L_P_H"] > 0 and r["T_G_ms"] > 0 and len(r["L_P"]) == 5 for r in study["rows"])
    assert (out / "sweep_pi_m.csv").read_text().startswith("m,L_P_H_W") and (out / "sweep_pi_m.png").exists()
    assert calls[0][0] == out and calls[0][6] == 7  # OUTPUT/heldout, reset seed 7
    assert "pi m = 2: L_P at H" in res.output
    res = CliRunner().invoke(sweep_wjepa_cmd, args)
    assert res.exit_code == 0 and "0 run, 2 already finished" in res.output
    res = sweep(out / "grid.toml", "-o", out, "--workers", "1")  # the written grid is the same study
    assert res.exit_code == 0 and "0 run, 2 already finished" in res.output and (out / "sweep_pi_m.json").exists()


@pytest.mark.slow
def test_sweep_resilience_runs_its_grid(cache, tmp_path):
    out = tmp_path / "r"
    res = CliRunner().invoke(
        sweep_resilience_cmd,
        [
            "-o",
            str(out),
            "--seeds",
            "0",
            "--ratios",
            "0.5",
            "--epochs",
            "1",
            "--max-steps",
            "12",
            "--onset",
            "4",
            "--spacing",
            "0.4",
            "--controller",
            "always",
            "--workers",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "4 cells: 4 run" in res.output
    rows = json.loads((out / "resilience.json").read_text())["rows"]
    assert [(r["scenario"], r["adapt"], r["ratio"], r["epochs"]) for r in rows] == [
        ("E7", False, None, None),
        ("E7", True, None, None),
        ("E8", False, None, None),
        ("E8", True, 0.5, 1),
    ]
    assert all(Path(r["run"], "trace.csv").exists() for r in rows)
    for f in ("resilience.csv", "e7_reward.png", "e8_grid.png", "grid.toml", "sweep.json"):
        assert (out / f).exists(), f
    assert sorted(p.parent.relative_to(out).as_posix() for p in out.glob("*/*/metrics.json")) == [
        "e7/adapt_s0",
        "e7/noadapt_s0",
        "e8/noadapt_s0",
        "e8/r0.5_E1_s0",
    ]


def test_prebuilt_atlases_report_their_nodes_and_are_shared(tmp_path, monkeypatch):
    """The atlases a grid needs are ray traced once up front, each followed node by node;
    E3 (handover) is E1's scene and radio, so its atlas is E1's, found cached; a cached atlas
    reports nothing."""
    from rfwm.experiments.closed_loop import ClosedLoopSpec
    from rfwm.experiments.sweep.run import prebuild_atlases

    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path / "cache"))
    specs = [ClosedLoopSpec(scenario=s, spacing=2.0, seed=k) for s in ("E1", "E3") for k in (0, 1)]
    calls, messages = [], []
    prebuild_atlases(specs, messages.append, lambda *a: calls.append(a))
    assert {label for label, _, _ in calls} == {"E1"} and len(messages) == 1
    done, total = calls[-1][1:]
    assert done == total > 0 and [c[1] for c in calls] == sorted(c[1] for c in calls)
    again = []
    prebuild_atlases(specs, None, lambda *a: again.append(a))
    assert again == []
