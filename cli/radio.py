"""``rfwm scene``, ``rfwm channel`` and ``rfwm atlas``: the scene and the Sionna RT channel."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import click
import numpy as np

from rfwm.infra.errors import InputError

from rfwm.cli.common import check_output_path, seed_option, user_errors, write_sidecar

SCENARIO_HELP = "Scenario: E1 nominal, E2 extra scatterers, E3 AP handover, E4 carrier 1.9/2.6 GHz."


def scenario_options(fn):
    """--scenario and --carrier, shared by every command that runs a scenario."""
    fn = click.option("--carrier", type=float, default=None, help="Carrier in Hz (E4: 1.9e9 or 2.6e9).")(fn)
    return click.option("--scenario", default="E1", show_default=True, help=SCENARIO_HELP)(fn)


def _grid_options(fn):
    fn = click.option("--spacing", type=float, default=None,
                      help="Atlas grid spacing in m [default: 0.15].")(fn)
    fn = click.option("--max-depth", type=int, default=None, help="Ray-tracing depth [default: 3].")(fn)
    fn = click.option("--diffraction/--no-diffraction", default=False, show_default=True,
                      help="Also trace first-order edge diffraction.")(fn)
    fn = click.option("--cache-dir", type=click.Path(path_type=Path), default=None,
                      help="Atlas cache directory [default: $RFWM_CACHE_DIR or ~/.cache/rfwm].")(fn)
    return fn


def _configs(spacing, max_depth, diffraction, cache_dir):
    import os

    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.radio.config import SolverConfig
    if cache_dir is not None:
        os.environ["RFWM_CACHE_DIR"] = str(cache_dir)
    grid = GridConfig() if spacing is None else GridConfig(spacing=spacing)
    solver = SolverConfig() if max_depth is None else SolverConfig(max_depth=max_depth)
    if not 0 <= solver.max_depth <= 8:
        raise InputError(f"--max-depth must be between 0 and 8, got {solver.max_depth}")
    return grid, dataclasses.replace(solver, diffraction=diffraction)


def _atlas_for(scenario, grid, solver):
    from tqdm import tqdm

    from rfwm.sim_bridge.radio.atlas import get_atlas
    bar = None

    def progress(done, total):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, desc=f"ray tracing {scenario.name} atlas", unit="node")
        bar.update(done - bar.n)

    atlas, built = get_atlas(scenario.scene, scenario.radio, solver, grid, progress=progress)
    if bar is not None:
        bar.close()
    return atlas, built


@click.command("scene")
@click.option("--scenario", default="E1", show_default=True, help=SCENARIO_HELP)
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG top view: road, objects, APs.")
@click.option("-o", "--output", type=click.Path(path_type=Path), default=None, help="Write the scene description JSON.")
@click.option("--export-xml", type=click.Path(path_type=Path), default=None,
              help="Write the Mitsuba XML scene (and meshes/) for Sionna RT into this directory.")
@seed_option
@user_errors
def scene_cmd(scenario, plot, output, export_xml, seed):
    """Show, save or export the scene description shared by Sionna RT and PyBullet.

    \b
    Examples:
      rfwm scene --plot scene.png
      rfwm scene --scenario E2 -o scene_e2.json --export-xml scene_e2/
    """
    from rfwm.experiments.scenarios import get_scenario
    sc = get_scenario(scenario)
    desc = sc.scene
    if output is not None:
        check_output_path(output, (".json",))
        desc.save(output)
        click.echo(f"wrote {output}")
    if export_xml is not None:
        from rfwm.sim_bridge.radio.mitsuba_export import export_mitsuba
        click.echo(f"wrote {export_mitsuba(desc, export_xml)}")
    if plot is not None:
        check_output_path(plot, (".png",))
        from rfwm.sim_bridge.scene.plots import plot_scene
        plot_scene(desc, plot, title=f"{sc.name}: {sc.description}")
        click.echo(f"wrote {plot}")
    road = desc.road
    click.echo(f"scene {desc.name} (hash {desc.hash()[:12]}): lap {road.length:.2f} m, {len(desc.boxes)} objects, "
               f"{len(desc.ap_sites)} AP sites, {len(desc.marker_s)} crossing markers")


@click.command("channel")
@click.option("--scenario", default="E1", show_default=True, help=SCENARIO_HELP)
@click.option("--laps", type=float, default=1.0, show_default=True, help="Laps of the reference trajectory.")
@click.option("--speed", type=float, default=0.4, show_default=True, help="Steady speed in m/s.")
@click.option("--carrier", type=float, default=None, help="Carrier in Hz (E4: 1.9e9 or 2.6e9).")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True,
              help="Output .npz: csi (T,3,8,16), poses, times, target_power, serving_ap, site_gain_db.")
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG of site gains and p_t along the lap.")
@_grid_options
@seed_option
@user_errors
def channel_cmd(scenario, laps, speed, carrier, output, plot, spacing, max_depth, diffraction, cache_dir, seed):
    """Drive the reference trajectory and write the Sionna RT uplink CSI at every 35 ms step.

    The channel comes from the scenario's ray-traced atlas (built once and cached, keyed
    by scene, radio, solver and grid settings). The output is the input of
    `rfwm spectrogram` and `rfwm persistence-image`.

    \b
    Examples:
      rfwm channel --scenario E1 -o csi.npz --plot channel.png
      rfwm channel --scenario E4 --carrier 2.6e9 --laps 2 --speed 0.3 -o csi_26.npz
    """
    from rfwm.infra.io import save_npz
    from rfwm.infra.constants import CONTROL_STEP_S
    from rfwm.sim_bridge.radio.channel import channel_trace, reference_drive
    from rfwm.experiments.scenarios import get_scenario

    check_output_path(output, (".npz",))
    sc = get_scenario(scenario, carrier)
    grid, solver = _configs(spacing, max_depth, diffraction, cache_dir)
    times, poses = reference_drive(sc.scene.road, speed, laps, start_s=sc.scene.start_s)
    atlas, built = _atlas_for(sc, grid, solver)
    t0 = time.perf_counter()
    trace = channel_trace(atlas, sc, times, poses)
    query_s = time.perf_counter() - t0
    save_npz(output, **trace.arrays())
    p = trace.target_power
    results = {"steps": int(len(times)), "csi_shape": list(trace.csi.shape), "atlas_key": atlas.meta["key"],
               "atlas_built": built, "query_us_per_step": query_s / len(times) * 1e6,
               "target_power_w": {"min": float(p.min()), "median": float(np.median(p)), "max": float(p.max())},
               "handovers": int(np.count_nonzero(np.diff(trace.serving)))}
    write_sidecar(output, "channel", {"scenario": sc.to_dict(), "laps": laps, "speed": speed, "dt": CONTROL_STEP_S,
                                      "grid": dataclasses.asdict(grid), "solver": dataclasses.asdict(solver),
                                      "seed": seed}, results)
    if plot is not None:
        check_output_path(plot, (".png",))
        from rfwm.sim_bridge.scene.plots import plot_channel_trace
        plot_channel_trace(trace, [ap.name for ap in sc.scene.ap_sites], plot, title=f"{sc.name} at {sc.radio.carrier_hz/1e9:g} GHz")
    click.echo(f"wrote {output}: csi {trace.csi.shape}, p_t {p.min():.3g}..{p.max():.3g} W "
               f"(median {np.median(p):.3g}), {results['handovers']} handover(s)")


@click.group("atlas")
def atlas_group():
    """Build and list cached ray-traced channel atlases.

    \b
    Examples:
      rfwm atlas build --scenario E2
      rfwm atlas info
    """


@atlas_group.command("build")
@scenario_options
@click.option("--rebuild", is_flag=True, help="Ray-trace again even if a cached atlas exists.")
@_grid_options
@seed_option
@user_errors
def atlas_build_cmd(scenario, carrier, rebuild, spacing, max_depth, diffraction, cache_dir, seed):
    """Ray-trace a scenario's atlas once and cache it.

    \b
    Examples:
      rfwm atlas build --scenario E1
      rfwm atlas build --scenario E4 --carrier 2.6e9 --spacing 0.1
    """
    from rfwm.sim_bridge.radio.atlas import atlas_path, get_atlas
    from rfwm.experiments.scenarios import get_scenario

    sc = get_scenario(scenario, carrier)
    grid, solver = _configs(spacing, max_depth, diffraction, cache_dir)
    if rebuild:
        atlas, built = get_atlas(sc.scene, sc.radio, solver, grid, rebuild=True)
    else:
        atlas, built = _atlas_for(sc, grid, solver)
    m = atlas.meta
    how = f"built in {m['build_seconds']:.1f} s" if built else "already cached"
    click.echo(f"atlas {m['key'][:12]} ({sc.name}, {sc.radio.carrier_hz/1e9:g} GHz): {atlas.n_nodes} nodes, "
               f"{how} -> {atlas_path(m['key'])}")


@atlas_group.command("info")
@click.option("--cache-dir", type=click.Path(path_type=Path), default=None,
              help="Atlas cache directory [default: $RFWM_CACHE_DIR or ~/.cache/rfwm].")
@click.option("--json", "as_json", is_flag=True, help="Print the metadata as JSON.")
@seed_option
@user_errors
def atlas_info_cmd(cache_dir, as_json, seed):
    """List cached atlases: key, scene, carrier, grid, nodes, size.

    \b
    Example:
      rfwm atlas info
    """
    import os

    from rfwm.sim_bridge.radio.atlas import cache_dir as default_dir
    from rfwm.sim_bridge.radio.atlas import list_cached

    from rfwm.cli.common import dumps
    if cache_dir is not None:
        os.environ["RFWM_CACHE_DIR"] = str(cache_dir)
    entries = list_cached()
    if as_json:
        click.echo(dumps(entries))
        return
    if not entries:
        click.echo(f"no cached atlases in {default_dir()}")
        return
    click.echo(f"{'key':12}  {'scene':18} {'GHz':>5} {'grid m':>6} {'depth':>5} {'nodes':>6} {'MB':>6} {'build s':>7}")
    for e in entries:
        click.echo(f"{e['key'][:12]}  {e['scene_name']:18} {e['radio']['carrier_hz']/1e9:5.2f} {e['grid']['spacing']:6.2f} "
                   f"{e['solver']['max_depth']:5d} {e['n_nodes']:6d} {e['size_bytes']/1e6:6.1f} {e['build_seconds']:7.1f}")
