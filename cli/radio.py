"""``rfwm scene``, ``rfwm channel`` and ``rfwm atlas``: the scene and the Sionna RT channel."""

from __future__ import annotations

from pathlib import Path

import click

from rfwm.cli.common import atlas_bar, claim_output, dumps, spec_from_options, spec_option, user_errors
from rfwm.experiments.radio import SCENARIO_HELP, AtlasInfoSpec, AtlasSpec, ChannelSpec, SceneSpec

__all__ = ["SCENARIO_HELP", "scenario_options", "scene_cmd", "channel_cmd", "atlas_group"]


def scenario_options(spec_cls):
    """--scenario, --scene and --carrier of ``spec_cls``, shared by every command that runs a scenario."""

    def decorate(fn):
        fn = spec_option(spec_cls, "carrier")(fn)
        fn = spec_option(spec_cls, "scene")(fn)
        return spec_option(spec_cls, "scenario")(fn)

    return decorate


def _grid_options(spec_cls):
    """--spacing, --max-depth, --diffraction/--no-diffraction and --cache-dir of ``spec_cls``."""

    def decorate(fn):
        fn = spec_option(spec_cls, "spacing")(fn)
        fn = spec_option(spec_cls, "max_depth")(fn)
        fn = spec_option(spec_cls, "diffraction", "--diffraction/--no-diffraction")(fn)
        return spec_option(spec_cls, "cache_dir")(fn)

    return decorate


@click.command("scene")
@spec_option(SceneSpec, "scenario")
@spec_option(SceneSpec, "scene")
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG top view: road, objects, APs.")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Write the scene description JSON (with --template: the scene file, default scene.toml).",
)
@click.option(
    "--export-xml",
    type=click.Path(path_type=Path),
    default=None,
    help="Write the Mitsuba XML scene (and meshes/) for Sionna RT into this directory.",
)
@click.option(
    "--template", is_flag=True, default=False, help="Write an editable example scene file (TOML) to -o and stop."
)
@click.option(
    "--example",
    type=click.Choice(("yard", "hall")),
    default=None,
    help="--template: which example; none: yard, the built-in scene.",
)
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@user_errors
def scene_cmd(plot, output, export_xml, template, example, force, **options):
    """Show, save or export the scene description shared by Sionna RT and PyBullet.

    --scene FILE reads a user scene file (road, objects, AP sites, radio; see
    docs/scenes.md); --template writes one to start from.

    \b
    Examples:
      rfwm scene --plot scene.png
      rfwm scene --scenario E2 -o scene_e2.json --export-xml scene_e2/
      rfwm scene --template                          # -> scene.toml (the built-in yard)
      rfwm scene --template --example hall -o hall.toml
      rfwm scene --scene hall.toml --plot hall.png
    """
    from rfwm.experiments.outputs import refuse_existing
    from rfwm.experiments.radio import write_scene

    if template:
        from rfwm.experiments.radio import write_scene_template

        output = Path("scene.toml") if output is None else output
        claim_output(output)
        refuse_existing(output, force)
        r = write_scene_template(output, example or "yard")
        click.echo(
            f"wrote {output}: scene {r['name']}, lap {r['lap_m']:.2f} m, {r['objects']} objects, "
            f"{r['ap_sites']} AP sites; use it with --scene {output}"
        )
        return
    refuse_existing(output, force, plot, export_xml)
    r = write_scene(spec_from_options(SceneSpec, options), output=output, export_xml=export_xml, plot=plot)
    for path in r["written"]:
        click.echo(f"wrote {path}")
    click.echo(
        f"scene {r['name']} (hash {r['hash'][:12]}): lap {r['lap_m']:.2f} m, {r['objects']} objects, "
        f"{r['ap_sites']} AP sites, {r['markers']} crossing markers"
    )


@click.command("channel")
@spec_option(ChannelSpec, "scenario")
@spec_option(ChannelSpec, "scene")
@spec_option(ChannelSpec, "laps")
@spec_option(ChannelSpec, "speed")
@spec_option(ChannelSpec, "carrier")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Output .npz: csi (T,3,8,16), poses, times, target_power, serving_ap, site_gain_db; "
    "none: csi_<scenario>.npz in the working directory.",
)
@click.option("--plot", type=click.Path(path_type=Path), default=None, help="PNG of site gains and p_t along the lap.")
@_grid_options(ChannelSpec)
@click.option("--force", is_flag=True, help="Overwrite existing outputs.")
@user_errors
def channel_cmd(output, plot, force, **options):
    """Drive the reference trajectory and write the Sionna RT uplink CSI at every 35 ms step.

    The channel comes from the scenario's ray-traced atlas (built once and cached, keyed
    by scene, radio, solver and grid settings). The output is the input of
    `rfwm spectrogram` and `rfwm persistence-image`.

    \b
    Examples:
      rfwm channel                                   # -> csi_e1.npz (+ csi_e1.json)
      rfwm channel --scene hall.toml --plot hall_channel.png
      rfwm channel --scenario E1 -o csi.npz --plot channel.png
      rfwm channel --scenario E4 --carrier 2.6e9 --laps 2 --speed 0.3 -o csi_26.npz
    """
    from rfwm.experiments.common import sidecar_path
    from rfwm.experiments.outputs import channel_output, refuse_existing
    from rfwm.experiments.radio import channel

    spec = spec_from_options(ChannelSpec, options)
    output = channel_output(spec.scenario, spec.scene) if output is None else output
    claim_output(output)
    refuse_existing(output, force, sidecar_path(output), plot)
    where = spec.scenario if spec.scene is None else f"{Path(spec.scene).stem} {spec.scenario}"
    with atlas_bar(f"ray tracing {where} atlas") as progress:
        r = channel(spec, output, plot=plot, atlas_progress=progress)
    p = r["target_power_w"]
    click.echo(
        f"wrote {output}: csi {tuple(r['csi_shape'])}, p_t {p['min']:.3g}..{p['max']:.3g} W "
        f"(median {p['median']:.3g}), {r['handovers']} handover(s)"
    )


@click.group("atlas")
def atlas_group():
    """Build and list cached ray-traced channel atlases.

    \b
    Examples:
      rfwm atlas build --scenario E2
      rfwm atlas info
    """


@atlas_group.command("build")
@scenario_options(AtlasSpec)
@spec_option(AtlasSpec, "rebuild")
@_grid_options(AtlasSpec)
@user_errors
def atlas_build_cmd(**options):
    """Ray-trace a scenario's atlas once and cache it.

    \b
    Examples:
      rfwm atlas build --scenario E1
      rfwm atlas build --scenario E4 --carrier 2.6e9 --spacing 0.1
    """
    from rfwm.experiments.radio import build_atlas_for

    spec = spec_from_options(AtlasSpec, options)
    with atlas_bar(f"ray tracing {spec.scenario} atlas") as progress:
        r = build_atlas_for(spec, atlas_progress=progress)
    how = f"built in {r['build_seconds']:.1f} s" if r["built"] else "already cached"
    click.echo(
        f"atlas {r['key'][:12]} ({r['scenario']}, {r['carrier_hz'] / 1e9:g} GHz): {r['n_nodes']} nodes, "
        f"{how} -> {r['path']}"
    )


@atlas_group.command("info")
@spec_option(AtlasInfoSpec, "cache_dir")
@click.option("--json", "as_json", is_flag=True, help="Print the metadata as JSON.")
@user_errors
def atlas_info_cmd(as_json, **options):
    """List cached atlases: key, scene, carrier, grid, nodes, size.

    \b
    Example:
      rfwm atlas info
    """
    from rfwm.experiments.radio import atlas_info

    r = atlas_info(spec_from_options(AtlasInfoSpec, options))
    entries = r["entries"]
    if as_json:
        click.echo(dumps(entries))
        return
    if not entries:
        click.echo(f"no cached atlases in {r['cache_dir']}")
        return
    click.echo(f"{'key':12}  {'scene':18} {'GHz':>5} {'grid m':>6} {'depth':>5} {'nodes':>6} {'MB':>6} {'build s':>7}")
    for e in entries:
        click.echo(
            f"{e['key'][:12]}  {e['scene_name']:18} {e['radio']['carrier_hz'] / 1e9:5.2f} "
            f"{e['grid']['spacing']:6.2f} {e['solver']['max_depth']:5d} {e['n_nodes']:6d} "
            f"{e['size_bytes'] / 1e6:6.1f} {e['build_seconds']:7.1f}"
        )
