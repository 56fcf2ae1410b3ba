"""The robot side: the PyBullet world generated from the scene (:mod:`.world`, with its
ground texture), the JetBot-like robot (:mod:`.jetbot`), the progress reward
(:mod:`.reward`), the gymnasium environment ``rfwm/RoadLoop-v0`` (:mod:`.env`), camera
perturbations of E7/E8 (:mod:`.perturbations`), the CarRacing pretraining domain
(:mod:`.carracing`) and episode roll-outs (:mod:`.rollout`).

Example::

    from rfwm.sim_bridge.robot import RoadLoopEnv
    env = RoadLoopEnv(scenario="E1")
    obs, info = env.reset(seed=0)    # obs (64, 64, 3) uint8, info["csi"] (3, 8, 16) complex64
"""

from rfwm.infra.lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "CameraConfig": "world",
        "RobotWorld": "world",
        "RobotConfig": "jetbot",
        "CommandFilter": "jetbot",
        "RewardConfig": "reward",
        "ProgressTracker": "reward",
        "RoadLoopEnv": "env",
        "Lighting": "perturbations",
        "MudPatches": "perturbations",
        "VisualPerturbation": "perturbations",
        "PERTURBATIONS": "perturbations",
        "CarRacingConfig": "carracing",
        "CarRacingDomain": "carracing",
        "CarRacingTeacher": "carracing",
        "carracing_transform": "carracing",
        "run_carracing_episode": "carracing",
        "run_episode": "rollout",
        "episode_summary": "rollout",
        "Policy": "rollout",
    },
)
