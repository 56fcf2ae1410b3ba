"""``rfwm sweep``: a grid of closed-loop runs, locally or on a Ray cluster, restartable."""
from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import click

from rfwm.infra.errors import InputError

from rfwm.cli.common import seed_option, user_errors, write_sidecar

# grid option name -> LoopSpec field (the rest are the same)
OPTION_FIELDS = {"repr": "kind", "cjepa": "cjepa_path", "wjepa": "wjepa_path", "dqn": "dqn_path",
                 "vae": "vae_path", "detector": "detector_path", "vit": "vit_path"}
_INTERNAL = {"detector", "detector_window", "kind"} | set(OPTION_FIELDS.values())


def grid_options() -> set[str]:
    from rfwm.cli.closed_loop import LoopSpec
    return {f.name for f in dataclasses.fields(LoopSpec)} - _INTERNAL | set(OPTION_FIELDS)


def loop_spec(config: dict):
    from rfwm.cli.closed_loop import LoopSpec
    kw = {OPTION_FIELDS.get(k, k): v for k, v in config.items()}
    for k in ("cjepa_path", "wjepa_path", "dqn_path", "vae_path", "detector_path", "vit_path"):
        if kw.get(k) is not None:
            kw[k] = Path(kw[k])
    return LoopSpec(**kw)


def run_cell(config: dict, out_dir: str, overlap: bool = True) -> dict:
    """One grid cell = one closed-loop run into ``out_dir`` (runs in a worker process)."""
    from rfwm.cli.closed_loop import execute_closed_loop
    m = execute_closed_loop(loop_spec(config), Path(out_dir), progress=False, overlap=overlap)
    m.pop("_title", None)
    return m


def run_cell_one_thread(config: dict, out_dir: str) -> dict:
    """:func:`run_cell` without the controller's background thread: for several cells
    at once, which already keep every CPU busy."""
    return run_cell(config, out_dir, overlap=False)


_TRAIN_SKIP = {"output", "resume"}


def _train_wjepa_command():
    from rfwm.cli.wjepa import train_wjepa_cmd
    return train_wjepa_cmd


def command_options(cmd) -> dict[str, click.Option]:
    """Grid option name (the long flag without '--', '_' for '-') -> click option."""
    out = {}
    for p in cmd.params:
        if isinstance(p, click.Option) and p.name not in _TRAIN_SKIP:
            flag = next(o for o in p.opts if o.startswith("--"))
            out[flag[2:].replace("-", "_")] = p
    return out


def command_argv(cmd, config: dict) -> list[str]:
    """The command line of a cell: ``--flag value``; booleans as ``--flag`` / ``--no-flag``."""
    opts, argv = command_options(cmd), []
    for key, value in config.items():
        p = opts[key]
        flag = next(o for o in p.opts if o.startswith("--"))
        if p.is_flag:
            if p.secondary_opts:
                argv.append(flag if value else p.secondary_opts[0])
            elif value:
                argv.append(flag)
        else:
            argv += [flag, str(value)]
    return argv


def run_train_wjepa_cell(config: dict, out_dir: str) -> dict:
    """One grid cell = one ``rfwm train-wjepa`` into ``out_dir/wjepa.pt``; its log goes to
    ``out_dir/cell.log``, its results become ``metrics.json``."""
    import contextlib
    import json

    from rfwm.infra.io import save_json

    cmd, out = _train_wjepa_command(), Path(out_dir)
    argv = command_argv(cmd, config) + ["-o", str(out / "wjepa.pt")]
    with open(out / "cell.log", "w") as log, contextlib.redirect_stderr(log), contextlib.redirect_stdout(log):
        try:
            cmd.main(args=argv, prog_name="rfwm train-wjepa", standalone_mode=False)
        except SystemExit as exc:           # user_errors: a one-line error, exit status 2
            if exc.code:
                log.flush()
                tail = (out / "cell.log").read_text().strip().splitlines()
                raise RuntimeError(tail[-1] if tail else f"train-wjepa exited with {exc.code}") from None
    side = json.loads((out / "wjepa.json").read_text())
    save_json(out / "config.json", {"kind": "train-wjepa", "config": config, "argv": argv})
    metrics = {"kind": "train-wjepa", **side["results"], "params": side["params"]}
    save_json(out / "metrics.json", metrics)
    return metrics


def grid_kinds() -> dict[str, set[str]]:
    return {"closed-loop": grid_options(), "train-wjepa": set(command_options(_train_wjepa_command()))}


RUNNERS = {"closed-loop": run_cell, "train-wjepa": run_train_wjepa_cell}


def prebuild_caches(cells, progress: bool = True) -> int:
    """Build each channel atlas the grid needs once, before the cells share it."""
    from rfwm.sim_bridge.radio.atlas import GridConfig, get_atlas
    from rfwm.experiments.loop import env_scenario
    from rfwm.experiments.scenarios import get_scenario

    seen = set()
    for c in cells:
        spec = loop_spec(c.config)
        key = (env_scenario(spec.scenario), spec.carrier, spec.spacing)
        if key in seen:
            continue
        seen.add(key)
        sc = get_scenario(key[0], key[1])
        grid = GridConfig() if spec.spacing is None else GridConfig(spacing=spec.spacing)
        _, built = get_atlas(sc.scene, sc.radio, None, grid)
        if built and progress:
            click.echo(f"built the {key[0]} atlas (carrier {sc.radio.carrier_hz / 1e9:g} GHz, "
                       f"spacing {grid.spacing} m)", err=True)
    return len(seen)


def _write_cells_csv(path: Path, cells, status, axes: list[str]) -> None:
    """One row per cell: its axis values, state and the scalar metrics of its run."""
    from rfwm.infra.io import atomic_path
    rows, keys = [], []
    for c in cells:
        st = status[c.name]
        scalars = {k: v for k, v in (st.metrics or {}).items()
                   if isinstance(v, (int, float, str, bool)) or v is None}
        keys += [k for k in scalars if k not in keys and k not in axes]
        rows.append(({a: c.config[a] for a in axes}, st.state, scalars))
    cols = axes + ["state"] + keys
    text = [",".join(cols)]
    for ax, state, sc in rows:
        vals = [ax[a] for a in axes] + [state] + [sc.get(k) for k in keys]
        text.append(",".join("" if v is None else str(v).replace(",", ";") for v in vals))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(text) + "\n")


@click.command("sweep")
@click.argument("grid_file", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Sweep directory (one folder per cell).")
@click.option("--engine", type=click.Choice(("local", "ray")), default="local", show_default=True,
              help="local: a process pool on this machine; ray: Ray tasks (a local instance without --address).")
@click.option("--address", default=None, help="Ray cluster: auto or HOST:PORT [default: start a local instance].")
@click.option("--workers", type=int, default=None, help="Parallel cells [default: the CPUs this process may use (its affinity set)].")
@click.option("--retries", type=int, default=1, show_default=True, help="Extra attempts for a failed cell.")
@seed_option
@user_errors
def sweep_cmd(grid_file, output, engine, address, workers, retries, seed):
    """Run every cell of a grid of closed-loop runs (or W-JEPA trainings); re-runs skip
    finished cells.

    GRID_FILE (TOML) names the axes (their cartesian product is the grid) and the options
    every cell shares, with the closed-loop option names (``max_steps``, ``repr``, ...; with
    ``kind = "train-wjepa"`` those of ``rfwm train-wjepa``: ``repr``, ``data``,
    ``segment_length``, ``dim``, ``window_length``, ``epochs``, ...):

    \b
        kind = "closed-loop"
        [fixed]
        max_steps = 4000
        [axes]
        scenario = ["E1", "E3"]
        controller = ["proposed", "always"]
        seed = [0, 1, 2]

    Each cell runs in OUTPUT/<axis values>/ with its config.json, metrics.json, trace.csv and
    plots; channel atlases are ray-traced once up front and shared (content-addressed
    cache). Writes OUTPUT/sweep.json (every cell's state, attempts, error) and
    OUTPUT/cells.csv (axis values and scalar metrics per cell). Then:
    ``rfwm report OUTPUT -o OUTPUT/report``. On a cluster, OUTPUT and the rfwm cache
    (RFWM_CACHE_DIR) must be on a filesystem every node sees, and rfwm installed on each.

    \b
    Examples:
      rfwm sweep grid.toml -o runs/study
      rfwm sweep grid.toml -o runs/study --workers 2 --retries 2
      rfwm sweep grid.toml -o /shared/study --engine ray --address auto
    """
    from tqdm import tqdm

    from rfwm.infra.cpus import usable_cpus
    from rfwm.infra.io import save_json
    from rfwm.experiments.sweep.engine import run_grid
    from rfwm.experiments.sweep.grid import load_grid

    if engine == "local" and address is not None:
        raise InputError("--address is for --engine ray")
    grid = load_grid(grid_file, grid_kinds())
    cells = grid.cells()
    if grid.kind == "closed-loop":
        for c in cells:
            loop_spec(c.config)                   # options that LoopSpec rejects fail here, before any run
    workers = usable_cpus() if workers is None else workers
    if workers < 1 or retries < 0:
        raise InputError(f"--workers must be >= 1 and --retries >= 0, got {workers}, {retries}")
    output.mkdir(parents=True, exist_ok=True)
    if grid.kind == "closed-loop":
        prebuild_caches(cells)
    bar = tqdm(total=len(cells), desc="sweep", unit="cell", file=sys.stderr)

    def update(status):
        states = [s.state for s in status.values()]
        finished = sum(s in ("done", "skipped", "failed") for s in states)
        bar.n = finished
        bar.set_postfix(done=states.count("done") + states.count("skipped"), failed=states.count("failed"),
                        running=states.count("running"), refresh=False)
        bar.refresh()

    runner = RUNNERS[grid.kind]
    if runner is run_cell and (engine != "local" or workers > 1):
        runner = run_cell_one_thread              # the cells already share the CPUs
    t0 = time.perf_counter()
    status = run_grid(cells, output, runner, grid.kind, engine, workers, address, retries, update)
    bar.close()
    rows = [{"name": s.name, "state": s.state, "attempts": s.attempts, "error": s.error,
             "hash": c.hash, "config": c.config} for c, s in zip(cells, status.values())]
    save_json(output / "sweep.json", {"grid": str(grid_file), "kind": grid.kind, "axes": grid.axes,
                                      "fixed": grid.fixed, "engine": engine, "workers": workers,
                                      "wall_s": time.perf_counter() - t0, "cells": rows})
    _write_cells_csv(output / "cells.csv", cells, status, list(grid.axes))
    write_sidecar(output / "sweep_config", "sweep", {"grid": str(grid_file), "engine": engine, "address": address,
                                                     "workers": workers, "retries": retries, "seed": seed},
                  {"cells": len(cells)})
    counts = {k: sum(r["state"] == k for r in rows) for k in ("done", "skipped", "failed")}
    click.echo(f"{len(cells)} cells: {counts['done']} run, {counts['skipped']} already finished, "
               f"{counts['failed']} failed; wrote {output / 'sweep.json'}")
    for r in rows:
        if r["state"] == "failed":
            click.echo(f"failed: {r['name']} after {r['attempts']} attempt(s): {r['error']}", err=True)
    if counts["failed"]:
        sys.exit(1)
    click.echo(f"next: rfwm report {output} -o {output / 'report'}")
