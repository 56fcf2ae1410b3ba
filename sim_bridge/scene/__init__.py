"""The one scene description both simulators are built from: boxes in ITU radio
materials, AP sites and the closed road (:mod:`.description`, :mod:`.road`), and PNG
figures of it (:mod:`.plots`).

Example::

    from rfwm.sim_bridge.scene import default_scene
    scene = default_scene()          # the built-in yard; scene.hash() keys every cache
"""

from rfwm.infra.lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "SCENE_FORMAT": "description",
        "RADIO_MATERIALS": "description",
        "Box": "description",
        "APSite": "description",
        "SceneDescription": "description",
        "default_scene": "description",
        "e2_extra_scatterers": "description",
        "Road": "road",
        "rounded_rectangle": "road",
        "plot_scene": "plots",
        "plot_trajectory": "plots",
        "draw_scene": "plots",
        "plot_channel_trace": "plots",
    },
)
