"""Simulation bridge: one scene description -> Sionna RT channel and PyBullet robot world.

Grouped by concept:

* :mod:`rfwm.sim_bridge.scene`: the scene description (boxes in ITU materials, AP sites,
  the road) that both simulators are built from, and its plots;
* :mod:`rfwm.sim_bridge.radio`: radio settings, Mitsuba export, Sionna RT ray tracing, the
  channel atlas and CSI along a drive;
* :mod:`rfwm.sim_bridge.robot`: the PyBullet world, the robot, the reward, the gymnasium
  environment, camera perturbations, CarRacing and episode roll-outs.

Importing the package registers the gymnasium environment ``rfwm/RoadLoop-v0``, so
``gymnasium.make("rfwm.sim_bridge:rfwm/RoadLoop-v0")`` works without a separate import.
"""

import rfwm  # noqa: F401  (importing rfwm points numba's cache at the source-keyed directory)

ENV_ID = "rfwm/RoadLoop-v0"


def register_env() -> str:
    """Register ``rfwm/RoadLoop-v0`` with gymnasium (idempotent); returns the id."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="rfwm.sim_bridge.robot.env:RoadLoopEnv")
    return ENV_ID


register_env()
