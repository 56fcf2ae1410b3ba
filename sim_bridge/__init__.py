"""Simulation bridge: one scene description -> Sionna RT channel and PyBullet robot world.

Importing the package registers the gymnasium environment ``rfwm/RoadLoop-v0``, so
``gymnasium.make("sim_bridge:rfwm/RoadLoop-v0")`` works without a separate import.
"""

import rfwm._numba_cache  # noqa: F401,E402  (importing rfwm points numba's cache at the source-keyed directory)

ENV_ID = "rfwm/RoadLoop-v0"


def register_env() -> str:
    """Register ``rfwm/RoadLoop-v0`` with gymnasium (idempotent); returns the id."""
    import gymnasium
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="sim_bridge.env:RoadLoopEnv")
    return ENV_ID


register_env()
