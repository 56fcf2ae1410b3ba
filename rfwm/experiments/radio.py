"""The scene and the Sionna RT channel: write or export the scene description, trace the
channel along the reference drive, build and list the cached ray-traced atlases.

Example::

    channel(ChannelSpec(scenario="E1", laps=0.5), Path("csi.npz"), plot=Path("channel.png"))
    build_atlas_for(AtlasSpec(scenario="E4", carrier=2.6e9))["key"]
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.experiments.common import argument_default, check_output_path, write_sidecar
from rfwm.experiments.scenarios import get_scenario
from rfwm.experiments.spec import Spec, param
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.io import save_npz
from rfwm.sim_bridge.radio.atlas import GridConfig
from rfwm.sim_bridge.radio.channel import reference_drive
from rfwm.sim_bridge.radio.config import SolverConfig

DEFAULT_SCENARIO = "E1"
SCENARIO_HELP = "Scenario: E1 nominal, E2 extra scatterers, E3 AP handover, E4 carrier 1.9/2.6 GHz."
CACHE_DIR_HELP = "Atlas cache directory; none: $RFWM_CACHE_DIR or ~/.cache/rfwm."

AtlasProgress = Callable[[int, int], None]  # (nodes ray-traced so far, nodes in the atlas)


def scenario_param():
    return param(DEFAULT_SCENARIO, SCENARIO_HELP)


def scene_param():
    """A user scene file (TOML or JSON, :mod:`rfwm.sim_bridge.scene.scene_file`) instead of the built-in yard."""
    return param(None, "User scene file (.toml/.json; see rfwm scene --template); none: the built-in yard.")


def carrier_param():
    return param(None, "Carrier in Hz (E4: 1.9e9 or 2.6e9).")


def spacing_param(help: str = "Channel atlas grid spacing in m."):
    """The atlas grid spacing in m; :class:`GridConfig` holds its default and its bounds."""
    return param(GridConfig.spacing, help)


def max_depth_param():
    return param(SolverConfig.max_depth, "Ray-tracing depth.", minimum=0, maximum=8)


def diffraction_param():
    return param(SolverConfig.diffraction, "Also trace first-order edge diffraction.")


def cache_dir_param():
    return param(None, CACHE_DIR_HELP)


@dataclass(frozen=True)
class SceneSpec(Spec):
    """The scene description of ``scenario`` (shared by Sionna RT and PyBullet), on the
    user scene file ``scene`` if one is given."""

    scenario: str = scenario_param()
    scene: Path | None = scene_param()


@dataclass(frozen=True)
class AtlasSpec(Spec):
    """A scenario's ray-traced atlas: grid ``spacing``, solver ``max_depth`` and
    ``diffraction``, cached under ``cache_dir`` (None: $RFWM_CACHE_DIR or ~/.cache/rfwm)."""

    scenario: str = scenario_param()
    scene: Path | None = scene_param()
    carrier: float | None = carrier_param()
    rebuild: bool = param(False, "Ray-trace again even if a cached atlas exists.")
    spacing: float = spacing_param("Atlas grid spacing in m.")
    max_depth: int = max_depth_param()
    diffraction: bool = diffraction_param()
    cache_dir: Path | None = cache_dir_param()

    def validate(self) -> "AtlasSpec":
        super().validate()
        GridConfig(spacing=self.spacing)
        return self


@dataclass(frozen=True)
class ChannelSpec(Spec):
    """The uplink CSI at every control step of the reference drive (``laps`` laps of the
    centre line at ``speed`` m/s) from the scenario's atlas."""

    scenario: str = scenario_param()
    scene: Path | None = scene_param()
    laps: float = param(float(argument_default(reference_drive, "laps")), "Laps of the reference trajectory.")
    speed: float = param(0.4, "Steady speed in m/s.")
    carrier: float | None = carrier_param()
    spacing: float = spacing_param("Atlas grid spacing in m.")
    max_depth: int = max_depth_param()
    diffraction: bool = diffraction_param()
    cache_dir: Path | None = cache_dir_param()

    def validate(self) -> "ChannelSpec":
        super().validate()
        GridConfig(spacing=self.spacing)
        return self


@dataclass(frozen=True)
class AtlasInfoSpec(Spec):
    """The cached atlases under ``cache_dir`` (None: $RFWM_CACHE_DIR or ~/.cache/rfwm)."""

    cache_dir: Path | None = cache_dir_param()


# ------------------------------------------------------------------ scene


def write_scene(
    spec: SceneSpec, *, output: Path | None = None, export_xml: Path | None = None, plot: Path | None = None
) -> dict:
    """Save the scene description (``output``, JSON), export it as a Mitsuba XML scene with
    meshes/ for Sionna RT (into directory ``export_xml``) and draw its top view (``plot``,
    PNG). Returns ``written`` (the files, in that order) and the scene's ``name``, ``hash``,
    ``lap_m`` (centre-line length), ``objects``, ``ap_sites`` and ``markers``."""
    check_output_path(output, (".json",))
    check_output_path(plot, (".png",))
    sc = get_scenario(spec.scenario, scene_file=spec.scene)
    desc = sc.scene
    written = []
    if output is not None:
        desc.save(output)
        written.append(output)
    if export_xml is not None:
        from rfwm.sim_bridge.radio.mitsuba_export import export_mitsuba

        written.append(export_mitsuba(desc, export_xml))
    if plot is not None:
        from rfwm.sim_bridge.scene.plots import plot_scene

        title = f"{sc.name}: {sc.description}"
        if spec.scene is not None:
            title = f"{desc.name} ({spec.scene}), {sc.name} at {sc.radio.carrier_hz / 1e9:g} GHz"
        plot_scene(desc, plot, title=title)
        written.append(plot)
    return {
        "written": written,
        "name": desc.name,
        "hash": desc.hash(),
        "lap_m": desc.road.length,
        "objects": len(desc.boxes),
        "ap_sites": len(desc.ap_sites),
        "markers": len(desc.marker_s),
    }


def write_scene_template(output: Path, example: str = "yard") -> dict:
    """Write the shipped example scene file ``example`` (``yard``: the built-in scene, or
    ``hall``) to ``output`` (.toml) for editing. Returns its ``name``, ``lap_m``,
    ``objects`` and ``ap_sites``."""
    from rfwm.sim_bridge.scene.scene_file import write_template

    check_output_path(output, (".toml",))
    desc = write_template(output, example).scene
    return {"name": desc.name, "lap_m": desc.road.length, "objects": len(desc.boxes), "ap_sites": len(desc.ap_sites)}


# ------------------------------------------------------------------ atlas


def use_cache_dir(cache_dir: Path | None) -> None:
    """Point the atlas cache at ``cache_dir`` for this process (sets $RFWM_CACHE_DIR, which
    every later atlas lookup reads); ``None`` leaves it as it is."""
    if cache_dir is not None:
        os.environ["RFWM_CACHE_DIR"] = str(cache_dir)


def atlas_configs(spec: AtlasSpec | ChannelSpec) -> tuple[GridConfig, SolverConfig]:
    """The grid and solver settings of ``spec`` (and its cache directory, see :func:`use_cache_dir`)."""
    use_cache_dir(spec.cache_dir)
    return GridConfig(spacing=spec.spacing), SolverConfig(max_depth=spec.max_depth, diffraction=spec.diffraction)


def build_atlas_for(spec: AtlasSpec, *, atlas_progress: AtlasProgress | None = None) -> dict:
    """Ray-trace the scenario's atlas once and cache it (again with ``spec.rebuild``).
    Returns ``key``, ``scenario``, ``carrier_hz``, ``n_nodes``, ``built`` (False: it was
    cached), ``build_seconds`` (of the cached or new atlas) and ``path``."""
    from rfwm.sim_bridge.radio.atlas import atlas_path, get_atlas

    spec.validate()
    sc = get_scenario(spec.scenario, spec.carrier, spec.scene)
    grid, solver = atlas_configs(spec)
    atlas, built = get_atlas(sc.scene, sc.radio, solver, grid, progress=atlas_progress, rebuild=spec.rebuild)
    m = atlas.meta
    return {
        "key": m["key"],
        "scenario": sc.name,
        "carrier_hz": sc.radio.carrier_hz,
        "n_nodes": atlas.n_nodes,
        "built": built,
        "build_seconds": m["build_seconds"],
        "path": atlas_path(m["key"]),
    }


def atlas_info(spec: AtlasInfoSpec) -> dict:
    """``cache_dir`` (the atlas directory) and ``entries``: the metadata of every cached
    atlas (key, scene_name, radio, grid, solver, n_nodes, size_bytes, build_seconds, ...)."""
    from rfwm.sim_bridge.radio.atlas import cache_dir, list_cached

    use_cache_dir(spec.cache_dir)
    return {"cache_dir": cache_dir(), "entries": list_cached()}


# ------------------------------------------------------------------ channel


def channel(
    spec: ChannelSpec, output: Path, *, plot: Path | None = None, atlas_progress: AtlasProgress | None = None
) -> dict:
    """Drive the reference trajectory and write the uplink CSI at every control step to
    ``output`` (.npz: csi (T, 3, 8, 16), poses, times, target_power, serving_ap,
    site_gain_db), its sidecar, and ``plot`` (.png of site gains and p_t along the lap).
    Returns ``steps``, ``csi_shape``, ``atlas_key``, ``atlas_built``,
    ``query_us_per_step``, ``target_power_w`` (min, median, max) and ``handovers``."""
    check_output_path(output, (".npz",))
    check_output_path(plot, (".png",))
    spec.validate()
    sc = get_scenario(spec.scenario, spec.carrier, spec.scene)
    grid, solver = atlas_configs(spec)
    times, poses = reference_drive(sc.scene.road, spec.speed, spec.laps, start_s=sc.scene.start_s)
    trace, results = _trace(sc, grid, solver, times, poses, atlas_progress)
    save_npz(output, **trace.arrays())
    write_sidecar(
        output,
        "channel",
        {
            "scenario": sc.to_dict(),
            "laps": spec.laps,
            "speed": spec.speed,
            "dt": CONTROL_STEP_S,
            "grid": dataclasses.asdict(grid),
            "solver": dataclasses.asdict(solver),
        },
        results,
    )
    if plot is not None:
        from rfwm.sim_bridge.scene.plots import plot_channel_trace

        plot_channel_trace(
            trace, [ap.name for ap in sc.scene.ap_sites], plot, title=f"{sc.name} at {sc.radio.carrier_hz / 1e9:g} GHz"
        )
    return results


def _trace(
    sc,
    grid: GridConfig,
    solver: SolverConfig,
    times: np.ndarray,
    poses: np.ndarray,
    atlas_progress: AtlasProgress | None,
):
    """The channel trace along (times, poses) and its summary."""
    from rfwm.sim_bridge.radio.atlas import get_atlas
    from rfwm.sim_bridge.radio.channel import channel_trace

    atlas, built = get_atlas(sc.scene, sc.radio, solver, grid, progress=atlas_progress)
    t0 = time.perf_counter()
    trace = channel_trace(atlas, sc, times, poses)
    query_s = time.perf_counter() - t0
    p = trace.target_power
    results = {
        "steps": int(len(times)),
        "csi_shape": list(trace.csi.shape),
        "atlas_key": atlas.meta["key"],
        "atlas_built": built,
        "query_us_per_step": query_s / len(times) * 1e6,
        "target_power_w": {"min": float(p.min()), "median": float(np.median(p)), "max": float(p.max())},
        "handovers": int(np.count_nonzero(np.diff(trace.serving))),
    }
    return trace, results
