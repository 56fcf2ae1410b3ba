"""``rfwm/RoadLoop-v0``: the robot world as a gymnasium environment, synchronized with the
Sionna RT channel.

Observation: the 64x64 CarRacing-style image T_theta(camera) (``observation="transformed"``,
default) or the raw camera RGB (``"raw"``), uint8 (64, 64, 3). Actions: ``Discrete(5)``
(coast, steer right, steer left, accelerate, brake) or, with ``action_mode="continuous"``,
``Box([0, -omega_max], [v_max, omega_max])`` = requested (v [m/s], omega [rad/s]). One step
is 35 ms. ``info`` carries, for the same instant as the observation: ``pose`` (x, y, yaw),
``velocity`` (forward m/s, yaw rate rad/s), ``csi`` (3, 8, 16) complex64 from the channel
atlas, ``mrc_gains`` (3, 16) its per-subcarrier MRC gains (:func:`rfwm.link.power.mrc_gains`),
``target_power`` [W], ``serving_ap``, ``camera`` (raw RGB), ``lateral`` [m],
``lap_completion``, ``markers_crossed`` and, at the end, ``termination``.

With ``env.defer_camera = True`` (what the closed loop sets) step and reset skip the camera:
they return ``obs = None`` and no ``camera``, and ``camera_observation()`` renders the frame
of the current state when it is needed (the same image: nothing moves in between).

``perturbation`` (:class:`rfwm.sim_bridge.robot.perturbations.VisualPerturbation`) changes the camera
from a chosen step on: E7's lighting (re-rendered) or E8's mud on the lens. ``scene_file``: a user
scene file (:mod:`rfwm.sim_bridge.scene.scene_file`) in place of the built-in yard.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rfwm.experiments.scenarios import get_scenario
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.link.power import PowerConfig, ServingSelector, mrc_gains, required_power_from_gains, site_gains_db_from_gains
from rfwm.observation import TransformParams, transform
from rfwm.sim_bridge.radio.atlas import GridConfig, get_atlas
from rfwm.sim_bridge.radio.config import SolverConfig
from rfwm.sim_bridge.robot.jetbot import CommandFilter, RobotConfig
from rfwm.sim_bridge.robot.perturbations import VisualPerturbation
from rfwm.sim_bridge.robot.reward import ProgressTracker, RewardConfig
from rfwm.sim_bridge.robot.world import CameraConfig, RobotWorld


class RoadLoopEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / CONTROL_STEP_S))}

    def __init__(
        self,
        scenario: str = "E1",
        carrier_hz: float | None = None,
        action_mode: str = "discrete",
        observation: str = "transformed",
        laps: int = 1,
        max_steps: int = 4000,
        reward: RewardConfig = RewardConfig(),
        theta: TransformParams = TransformParams(),
        camera: CameraConfig = CameraConfig(),
        robot: RobotConfig = RobotConfig(),
        grid: GridConfig | None = None,
        solver: SolverConfig | None = None,
        power: PowerConfig = PowerConfig(),
        start_noise: bool = True,
        render_mode: str | None = None,
        atlas_progress=None,
        perturbation: VisualPerturbation = VisualPerturbation(),
        scene_file=None,
    ):
        if action_mode not in ("discrete", "continuous"):
            raise ValueError(f"action_mode must be 'discrete' or 'continuous', got {action_mode!r}")
        if observation not in ("transformed", "raw"):
            raise ValueError(f"observation must be 'transformed' or 'raw', got {observation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.scenario = get_scenario(scenario, carrier_hz, scene_file)
        self.scene = self.scenario.scene
        self.action_mode, self.observation_kind, self.render_mode = action_mode, observation, render_mode
        self.laps, self.max_steps, self.theta, self.power_cfg = int(laps), int(max_steps), theta, power
        self.start_noise = start_noise
        self.perturbation = perturbation
        self.holding = False  # set by a controller that pauses the robot on purpose (see ProgressTracker)
        # True: step/reset return obs None and no info["camera"]; camera_observation()
        # renders the frame on demand (the closed loop renders only the frames it sends)
        self.defer_camera = False
        self._frame = None
        self.robot_cfg = robot
        self.world = RobotWorld(self.scene, robot, camera, dt=CONTROL_STEP_S)
        self.filter = CommandFilter(robot, CONTROL_STEP_S)
        self.road = self.scene.road
        self.tracker = ProgressTracker(self.road, np.asarray(self.scene.marker_s), self.laps, reward)
        self.atlas, _ = get_atlas(self.scene, self.scenario.radio, solver, grid, progress=atlas_progress)
        self.serving = ServingSelector(len(self.scene.ap_sites), self.scenario.serving_policy, self.scenario.fixed_site)
        shape = (camera.height_px, camera.width, 3)
        self.observation_space = spaces.Box(0, 255, shape, dtype=np.uint8)
        if action_mode == "discrete":
            self.action_space = spaces.Discrete(5)
        else:
            self.action_space = spaces.Box(
                np.array([0.0, -robot.omega_max], dtype=np.float32),
                np.array([robot.v_max, robot.omega_max], dtype=np.float32),
            )
        self._steps = 0
        self._last_camera = None
        self._pose = None

    # -- helpers ---------------------------------------------------------------------------
    def camera_observation(self) -> tuple[np.ndarray, np.ndarray]:
        """(observation, raw camera RGB) at the current state, rendered at most once per
        step (the image step/reset return, or, with ``defer_camera``, the one they skipped)."""
        if self._frame is None:
            p = self.perturbation
            camera = p.camera(self.world.render(p.lighting(self._steps).render_kwargs(), self._pose), self._steps)
            obs = transform(camera, self.theta) if self.observation_kind == "transformed" else camera
            self._frame = (obs, camera)
            self._last_camera = camera
        return self._frame

    def _observe(self, pose: np.ndarray | None = None, velocity: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
        """Camera, transformed observation and the channel at this instant; ``pose`` and
        ``velocity`` are passed in when the caller already read them this step."""
        self._frame = None
        pose = self.world.pose() if pose is None else pose
        velocity = self.world.velocity() if velocity is None else velocity
        self._pose = tuple(float(v) for v in pose)  # the camera's pose until the next step
        obs, camera = (None, None) if self.defer_camera else self.camera_observation()
        csi = self.atlas.csi(pose[:2])
        gains = mrc_gains(csi)  # (S, K), shared by everything below
        serving = self.serving.update(site_gains_db_from_gains(gains))
        info = {
            "pose": pose,
            "velocity": velocity,
            "csi": csi,
            "mrc_gains": gains,
            "target_power": float(required_power_from_gains(gains[serving], self.power_cfg)),
            "serving_ap": int(serving),
            "lap_completion": self.tracker.lap_completion,
            "markers_crossed": int(self.tracker.crossed),
            "time_s": self._steps * CONTROL_STEP_S,
        }
        if camera is not None:
            info["camera"] = camera
        return obs, info

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        s0 = float(options.get("start_s", self.scene.start_s))
        lateral, dyaw = 0.0, 0.0
        if self.start_noise and not options.get("exact_start", False):
            lateral = float(self.np_random.uniform(-0.05, 0.05))
            dyaw = float(self.np_random.uniform(-0.1, 0.1))
        xy, heading = self.road.point_at(s0)
        xy = xy + lateral * np.array([-np.sin(heading), np.cos(heading)])
        self.world.reset(float(xy[0]), float(xy[1]), float(heading + dyaw))
        self.filter.reset()
        self.serving.reset()
        self.tracker.reset(float(self.road.project(xy)[0]))
        self._steps = 0
        obs, info = self._observe()
        info["lateral"] = lateral
        return obs, info

    def step(self, action):
        if self.action_mode == "discrete":
            a = int(np.asarray(action).item())
            if not 0 <= a < 5:
                raise ValueError(f"action must be in 0..4, got {action!r}")
            v, omega = self.filter.discrete(a)
        else:
            a = np.asarray(action, dtype=np.float64).reshape(2)
            v, omega = self.filter.continuous(float(a[0]), float(a[1]))
        self.world.step(v, omega)
        self._steps += 1
        pose, vel, tilt = self.world.state()
        reward, terminated, reason, lateral = self.tracker.update(pose[:2], float(vel[0]), tilt, holding=self.holding)
        truncated = not terminated and self._steps >= self.max_steps
        obs, info = self._observe(pose, vel)
        info.update(lateral=lateral, command=np.array([v, omega]), total_reward=self.tracker.total)
        if terminated or truncated:
            info["termination"] = reason or "max_steps"
        return obs, float(reward), bool(terminated), bool(truncated), info

    def future_target_powers(self, actions) -> np.ndarray:
        """The target power p [W] the serving AP's channel will need after each of
        ``actions`` (run from the current state, in this env's action mode), shape
        (len(actions),): the robot's physics and command filter are stepped ahead, the
        channel read from the atlas, and everything is put back exactly as it was (the
        progress tracker, the serving AP and the step count are not touched). The oracle
        forecast of :class:`rfwm.link.forecasters.OracleForecaster`.

        Example::

            p_true = env.future_target_powers([3, 3, 0])     # (3,) W
        """
        client = self.world.client
        state = client.saveState()
        filter_state = (self.filter.v, self.filter.omega)
        serving = self.serving.current if self.serving.current is not None else self.serving.fixed_site
        out = np.empty(len(actions))
        try:
            for k, action in enumerate(actions):
                if self.action_mode == "discrete":
                    v, omega = self.filter.discrete(int(np.asarray(action).item()))
                else:
                    a = np.asarray(action, dtype=np.float64).reshape(2)
                    v, omega = self.filter.continuous(float(a[0]), float(a[1]))
                self.world.step(v, omega)
                gains = mrc_gains(self.atlas.csi(self.world.pose()[:2]))
                out[k] = required_power_from_gains(gains[serving], self.power_cfg)
        finally:
            client.restoreState(stateId=state)
            client.removeState(state)
            self.filter.v, self.filter.omega = filter_state
        return out

    def render(self):
        if self.render_mode == "rgb_array":
            return self._last_camera.copy() if self._last_camera is not None else self.world.render()
        return None

    def close(self):
        self.world.close()
