"""``rfwm sweep``: the cells of a grid file, locally or on a Ray cluster, restartable, then the
grid's study."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from rfwm.cli.common import (
    LazyBar,
    atlas_bar,
    claim_output,
    option_group,
    spec_from_options,
    spec_option,
    user_errors,
    write_sidecar,
)
from rfwm.experiments.sweep.run import SweepSpec

#: --engine, --address, --workers and --retries (shared by the study commands).
engine_options = option_group(
    spec_option(SweepSpec, "engine"),
    spec_option(SweepSpec, "address"),
    spec_option(SweepSpec, "workers"),
    spec_option(SweepSpec, "retries"),
)


def _bar(total: int, desc: str):
    """A tqdm bar and the ``on_update(status)`` that keeps it and its counts current."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="cell", file=sys.stderr)

    def update(status):
        states = [s.state for s in status.values()]
        bar.n = sum(s in ("done", "skipped", "failed") for s in states)
        bar.set_postfix(
            done=states.count("done") + states.count("skipped"),
            failed=states.count("failed"),
            running=states.count("running"),
            refresh=False,
        )
        bar.refresh()

    return bar, update


def _parallel(spec: SweepSpec) -> bool:
    return spec.engine != "local" or spec.resolved_workers() > 1


def run_sweep_command(spec: SweepSpec, output: Path, desc: str = "sweep", force: bool = False, plan=None) -> dict:
    """Plan (unless given), run and report a sweep: a progress bar, one summary line, the
    failed cells on stderr and exit status 1 if any failed. ``force``: rerun finished cells too."""
    from rfwm.experiments.sweep.run import forget_cells, plan_sweep, run_sweep

    plan = (plan or plan_sweep(spec.grid, parallel=_parallel(spec))).only(spec.only)
    output.mkdir(parents=True, exist_ok=True)
    if force:
        forget_cells(plan, output)
    bar, update = _bar(len(plan.tasks), desc)
    atlas_bars: dict[str, LazyBar] = {}

    def atlas_progress(label: str, done: int, total: int) -> None:
        if label not in atlas_bars:  # the atlases are built one after the other
            for b in atlas_bars.values():
                b.close()
        atlas_bars.setdefault(label, atlas_bar(f"ray tracing {label} atlas")).to(done, total)

    try:
        result = run_sweep(
            spec,
            output,
            plan=plan,
            on_update=update,
            on_message=lambda m: click.echo(m, err=True),
            atlas_progress=atlas_progress,
        )
    finally:
        for b in atlas_bars.values():
            b.close()
        bar.close()
    write_sidecar(output / "sweep_config", "sweep", spec.to_dict(), {"cells": result["cells"]})
    n = result["counts"]
    click.echo(
        f"{result['cells']} cells: {n['done']} run, {n['skipped']} already finished, {n['failed']} failed; "
        f"wrote {result['sweep']}"
    )
    for r in result["failed"]:
        click.echo(f"failed: {r['name']} after {r['attempts']} attempt(s): {r['error']}", err=True)
    if n["failed"]:
        sys.exit(1)
    return result


def run_study(command: str, study_spec, output: Path, engine_kwargs: dict, force: bool = False) -> dict:
    """A study command: its grid validated, written to OUTPUT/grid.toml and run like ``rfwm
    sweep``; returns the study's summary."""
    from rfwm.experiments.sweep.aliases import study_grid_text
    from rfwm.experiments.sweep.run import plan_sweep
    from rfwm.infra.io import atomic_path

    spec = spec_from_options(SweepSpec, engine_kwargs | {"grid": output / "grid.toml"})
    text = study_grid_text(study_spec, output, command)
    plan = plan_sweep(spec.grid, parallel=_parallel(spec), text=text)  # every cell valid before it is written
    output.mkdir(parents=True, exist_ok=True)
    with atomic_path(spec.grid) as tmp:
        tmp.write_text(text)
    click.echo(f"wrote {spec.grid} (rerun: rfwm sweep {spec.grid} -o {output})", err=True)
    return run_sweep_command(spec, output, desc=command, force=force, plan=plan)["study"]


@click.command("sweep")
@click.argument("grid", type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Sweep directory (one folder per cell); none: runs/<grid name>.",
)
@engine_options
@spec_option(SweepSpec, "only", multiple=True)
@spec_option(SweepSpec, "seed")
@user_errors
def sweep_cmd(grid, output, engine, address, workers, retries, only, seed):
    """Run every cell of a grid (closed loops, W-JEPA or C-JEPA trainings), then its study;
    re-runs skip finished cells.

    GRID (TOML) names the kind of its cells, the values every cell shares and the axes
    (their cartesian product is the grid), with the field names of the kind's spec (the
    long flags of its command, '_' for '-'): ``kind = "closed-loop"`` (rfwm closed-loop),
    ``"train-wjepa"`` (rfwm train-wjepa) or ``"train-cjepa"`` (rfwm train-cjepa):

    \b
        kind = "closed-loop"
        [fixed]
        max_steps = 4000
        [axes]
        scenario = ["E1", "E3"]
        controller = ["proposed", "always"]
        seed = [0, 1, 2]

    ``[[blocks]]`` (each with ``folder``, ``fixed``, ``axes``) add sub-grids; ``name =
    "e8/r{ratio:g}_s{seed}"`` (top level or per block) names the cells' folders from their
    values; ``study = "wjepa" | "resilience" | "transfer"`` (options in ``[study_options]``)
    post-processes the finished cells (benchmarks/grids/ holds the shipped study grids). Every cell is
    validated before the first one runs; relative paths resolve against the working
    directory.

    Each cell runs in OUTPUT/<axis values>/ (its cell.json, config.json, metrics.json and
    the run's files); channel atlases are ray-traced once up front and shared
    (content-addressed cache). Writes OUTPUT/sweep.json (every cell's state, attempts,
    error) and OUTPUT/cells.csv (axis values and scalar metrics per cell). Then, for closed
    loops: ``rfwm report OUTPUT -o OUTPUT/report``. On a cluster, OUTPUT and the rfwm cache
    (RFWM_CACHE_DIR) must be on a filesystem every node sees, and rfwm installed on each.

    \b
    Examples:
      rfwm sweep benchmarks/grids/e1_controllers.toml          # -> runs/e1_controllers/
      rfwm sweep benchmarks/grids/e1_controllers.toml -o runs/e1_table
      rfwm sweep grid.toml -o runs/study --workers 2 --retries 2
      rfwm sweep benchmarks/grids/schedules.toml -o runs/schedules --only 'E3/*'
      rfwm sweep grid.toml -o /shared/study --engine ray --address auto
    """
    output = Path("runs") / Path(grid).stem if output is None else output
    claim_output(output, directory=True)
    spec = spec_from_options(
        SweepSpec,
        {
            "grid": grid,
            "engine": engine,
            "address": address,
            "workers": workers,
            "retries": retries,
            "only": only,
            "seed": seed,
        },
    )
    result = run_sweep_command(spec, output)
    if result["study"] is not None:
        click.echo(json.dumps({k: v for k, v in result["study"].items() if k not in ("rows", "files")}, default=str))
    elif result["kind"] == "closed-loop":
        click.echo(f"next: rfwm report {output} -o {output / 'report'}")
