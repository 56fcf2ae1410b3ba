"""The radio side: settings (:mod:`.config`), scene export to Mitsuba (:mod:`.mitsuba_export`),
Sionna RT ray tracing (:mod:`.ray_tracing`), the channel atlas queried per pose
(:mod:`.atlas`) and CSI along a drive (:mod:`.channel`).

Example::

    from rfwm.sim_bridge.radio import GridConfig, RadioConfig, get_atlas
    from rfwm.sim_bridge.scene import default_scene
    atlas = get_atlas(default_scene(), RadioConfig(), grid=GridConfig(spacing=0.15))
"""

from rfwm.infra.lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "RadioConfig": "config",
        "SolverConfig": "config",
        "SPEED_OF_LIGHT": "config",
        "export_mitsuba": "mitsuba_export",
        "scene_xml": "mitsuba_export",
        "PathTable": "ray_tracing",
        "RayTracer": "ray_tracing",
        "csi_from_paths": "ray_tracing",
        "ATLAS_FORMAT": "atlas",
        "GridConfig": "atlas",
        "ChannelAtlas": "atlas",
        "build_atlas": "atlas",
        "get_atlas": "atlas",
        "list_cached": "atlas",
        "cache_dir": "atlas",
        "ChannelTrace": "channel",
        "channel_trace": "channel",
        "reference_drive": "channel",
        "import_sionna_rt": "drjit_setup",
        "MissingLLVMError": "drjit_setup",
    },
)
