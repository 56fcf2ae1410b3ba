"""The PyBullet robot world generated from the scene description.

Flat ground with the road texture, the scene's boxes (E2's scatterers included: they are
part of the description), and the JetBot-like robot. The camera rides on the robot
``camera_ahead`` m in front of it and ``camera_height`` m up, looking straight down, and
renders RGB with PyBullet's CPU (TinyRenderer) renderer. Each world owns its own
PyBullet client (``DIRECT``), so several can coexist.
"""

from __future__ import annotations

import hashlib
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.io import atomic_path, cache_root
from rfwm.sim_bridge.robot.ground_texture import layout_for, render_ground
from rfwm.sim_bridge.robot.jetbot import RobotConfig, _clip, robot_urdf, wheel_speeds
from rfwm.sim_bridge.scene.description import SceneDescription


@dataclass(frozen=True)
class CameraConfig:
    """Top-down camera fixed to the robot: offsets [m], vertical field of view [deg], pixels."""

    ahead: float = 0.6
    height: float = 0.3
    fov_deg: float = 100.0
    width: int = 64
    height_px: int = 64


GROUND_RGBA = [0.39, 0.74, 0.37, 1]


def ground_frame(
    ground_size: tuple[float, float], layout, overlap: float = 0.01
) -> list[tuple[float, float, float, float]]:
    """The ground outside the texture's rectangle as four rectangles ``(centre x, centre y,
    half width, half height)`` [m] (bottom, top, left, right strips). They reach ``overlap``
    under the texture and under each other, so no pixel falls through a seam."""
    gx, gy = ground_size
    X0, Y0, X1, Y1 = -gx / 2, -gy / 2, gx / 2, gy / 2
    x0, y0 = max(layout.origin[0], X0) + overlap, max(layout.origin[1], Y0) + overlap
    x1, y1 = min(layout.origin[0] + layout.size[0], X1) - overlap, min(layout.origin[1] + layout.size[1], Y1) - overlap
    rects = [
        (X0, Y0, X1, y0),
        (X0, y1, X1, Y1),
        (X0, y0 - overlap, x0, y1 + overlap),
        (x1, y0 - overlap, X1, y1 + overlap),
    ]
    return [((a + b) / 2, (lo + hi) / 2, (b - a) / 2, (hi - lo) / 2) for a, lo, b, hi in rects if b > a and hi > lo]


def world_cache_dir(scene: SceneDescription) -> Path:
    return cache_root() / "world" / scene.hash()[:16]


def _ground_assets(scene: SceneDescription) -> tuple[Path, Path, object]:
    """Texture PNG and the textured quad OBJ for the road area (cached per scene hash)."""
    from PIL import Image

    road = scene.road
    layout = layout_for(road)
    d = world_cache_dir(scene)
    d.mkdir(parents=True, exist_ok=True)
    tag = hashlib.sha256(repr(layout).encode()).hexdigest()[:8]
    png, obj = d / f"ground_{tag}.png", d / f"ground_{tag}.obj"
    if not png.exists():
        img = render_ground(road, layout)
        with atomic_path(png) as tmp:
            Image.fromarray(img).save(tmp, format="PNG")
    if not obj.exists():
        x0, y0 = layout.origin
        x1, y1 = x0 + layout.size[0], y0 + layout.size[1]
        text = (
            f"v {x0} {y0} 0\nv {x1} {y0} 0\nv {x1} {y1} 0\nv {x0} {y1} 0\n"
            "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\nf 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n"
        )
        with atomic_path(obj) as tmp:
            tmp.write_text(text)
    return png, obj, layout


class RobotWorld:
    """One PyBullet simulation of the scene with the robot.

    ``step(v, omega)`` advances one control step (``dt`` seconds of physics) with the wheel
    motors tracking the body command; ``pose()`` gives (x, y, yaw); ``render()`` the camera.
    """

    def __init__(
        self,
        scene: SceneDescription,
        robot: RobotConfig = RobotConfig(),
        camera: CameraConfig = CameraConfig(),
        dt: float = CONTROL_STEP_S,
        substeps: int = 7,
    ):
        from rfwm.infra.quiet import import_pybullet, quiet_c_output

        pb, bullet_client = import_pybullet()
        self.pb = pb
        self.scene, self.robot_cfg, self.camera_cfg, self.dt = scene, robot, camera, dt
        with quiet_c_output():  # PyBullet prints argv[0]= from C when a client connects
            self.client = bullet_client.BulletClient(connection_mode=pb.DIRECT)
        self._substeps = substeps
        self._setup()
        self._proj = self.client.computeProjectionMatrixFOV(camera.fov_deg, camera.width / camera.height_px, 0.02, 3.0)

    def _setup(self) -> None:
        """(Re)build the whole simulation; a fresh build is what makes episodes bit-reproducible
        (restoreState keeps solver warm-start caches that perturb the first steps)."""
        c = self.client
        c.resetSimulation()
        c.setGravity(0, 0, -9.81)
        # one stepSimulation() advances fixedTimeStep, internally split into numSubSteps
        c.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=self._substeps, deterministicOverlappingPairs=1)
        self._build()

    def _build(self) -> None:
        c, pb, scene = self.client, self.pb, self.scene
        gx, gy = scene.ground_size
        ground_col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[gx / 2, gy / 2, 0.05])
        # fully transparent: TinyRenderer skips it, and without any visual shape PyBullet
        # would draw the collision box instead (white)
        ground_vis = c.createVisualShape(
            pb.GEOM_BOX, halfExtents=[gx / 2, gy / 2, 0.05], rgbaColor=GROUND_RGBA[:3] + [0]
        )
        self.ground = c.createMultiBody(0, ground_col, ground_vis, basePosition=[0, 0, -0.05])
        c.changeDynamics(self.ground, -1, lateralFriction=1.0)
        png, obj, layout = _ground_assets(scene)
        # The ground is drawn only where the road texture does not cover it: TinyRenderer
        # shades every covered pixel of every layer, and a full ground box under the
        # textured quad doubled the camera's cost for pixels nobody sees. The frame of
        # boxes renders exactly as the full box did there (same primitive, same colour).
        self.ground_frame = []
        for cx, cy, hx, hy in ground_frame(scene.ground_size, layout):
            body = c.createMultiBody(
                0, -1, c.createVisualShape(pb.GEOM_BOX, halfExtents=[hx, hy, 0.05]), basePosition=[cx, cy, -0.05]
            )
            c.changeVisualShape(body, -1, rgbaColor=GROUND_RGBA)
            self.ground_frame.append(body)
        quad_vis = c.createVisualShape(pb.GEOM_MESH, fileName=str(obj), meshScale=[1, 1, 1])
        self.road_quad = c.createMultiBody(0, -1, quad_vis, basePosition=[0, 0, 0.0005])
        c.changeVisualShape(self.road_quad, -1, textureUniqueId=c.loadTexture(str(png)), rgbaColor=[1, 1, 1, 1])
        self.boxes = []
        for b in scene.boxes:
            half = [s / 2 for s in b.size]
            col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=half)
            vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=list(b.color) + [1])
            orn = c.getQuaternionFromEuler([0, 0, b.yaw])
            self.boxes.append(c.createMultiBody(0, col, vis, basePosition=list(b.center), baseOrientation=orn))
        urdf = (
            world_cache_dir(scene) / f"robot_{hashlib.sha256(robot_urdf(self.robot_cfg).encode()).hexdigest()[:8]}.urdf"
        )
        if not urdf.exists():
            with atomic_path(urdf) as tmp:
                tmp.write_text(robot_urdf(self.robot_cfg))
        self.robot = c.loadURDF(str(urdf), basePosition=[0, 0, self.robot_cfg.wheel_radius + 0.001])
        names = {c.getJointInfo(self.robot, j)[1].decode(): j for j in range(c.getNumJoints(self.robot))}
        self.wheels = [names["left_wheel_joint"], names["right_wheel_joint"]]
        for j in self.wheels:
            c.changeDynamics(self.robot, j, lateralFriction=1.2, rollingFriction=0.0, spinningFriction=0.0)
        c.changeDynamics(
            self.robot, names["caster_joint"], lateralFriction=0.0, rollingFriction=0.0, spinningFriction=0.0
        )

    def reset(self, x: float, y: float, yaw: float) -> None:
        """Rebuild the simulation and place the robot at rest at (x, y, yaw)."""
        c = self.client
        self._setup()
        orn = c.getQuaternionFromEuler([0, 0, yaw])
        c.resetBasePositionAndOrientation(self.robot, [x, y, self.robot_cfg.wheel_radius + 0.001], orn)
        c.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0])
        for j in self.wheels:
            c.resetJointState(self.robot, j, 0.0, 0.0)

    def step(self, v: float, omega: float) -> None:
        """Apply the body command (v [m/s], omega [rad/s]) through the wheel motors for one step."""
        left, right = wheel_speeds(v, omega, self.robot_cfg)
        self.client.setJointMotorControlArray(
            self.robot,
            self.wheels,
            self.pb.VELOCITY_CONTROL,
            targetVelocities=[left, right],
            forces=[self.robot_cfg.wheel_force] * 2,
        )
        self.client.stepSimulation()

    def pose(self) -> np.ndarray:
        """(x, y, yaw) [m, m, rad] of the chassis."""
        pos, orn = self.client.getBasePositionAndOrientation(self.robot)
        yaw = self.client.getEulerFromQuaternion(orn)[2]
        return np.array([pos[0], pos[1], yaw])

    def tilt(self) -> float:
        """Angle between the chassis' up axis and the world's [rad] (overturn detection)."""
        _, orn = self.client.getBasePositionAndOrientation(self.robot)
        return self._tilt(orn)

    def _tilt(self, orn) -> float:
        m = self.client.getMatrixFromQuaternion(orn)
        return float(np.arccos(_clip(m[8], -1.0, 1.0)))

    def velocity(self) -> np.ndarray:
        """(forward speed [m/s], yaw rate [rad/s]) in the robot frame."""
        return self._velocity(self.pose()[2])

    def _velocity(self, yaw: float) -> np.ndarray:
        lin, ang = self.client.getBaseVelocity(self.robot)
        return np.array([lin[0] * np.cos(yaw) + lin[1] * np.sin(yaw), ang[2]])

    def state(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(pose, velocity, tilt) as :meth:`pose`, :meth:`velocity` and :meth:`tilt` give
        them, from one read of the base state (the per-step path)."""
        pos, orn = self.client.getBasePositionAndOrientation(self.robot)
        yaw = self.client.getEulerFromQuaternion(orn)[2]
        return np.array([pos[0], pos[1], yaw]), self._velocity(yaw), self._tilt(orn)

    def render(self, light: dict | None = None, pose: np.ndarray | None = None) -> np.ndarray:
        """Camera RGB ``(H, W, 3)`` uint8; image up = robot forward. ``light``: TinyRenderer
        light keywords (:meth:`rfwm.sim_bridge.robot.perturbations.Lighting.render_kwargs`); none = the
        renderer's default light. ``pose``: the current :meth:`pose`, when already read."""
        cam, c = self.camera_cfg, self.client
        x, y, yaw = self.pose() if pose is None else pose
        fwd = np.array([np.cos(yaw), np.sin(yaw)])
        eye = [x + cam.ahead * fwd[0], y + cam.ahead * fwd[1], cam.height]
        target = [eye[0], eye[1], 0.0]
        view = c.computeViewMatrix(eye, target, [fwd[0], fwd[1], 0.0])
        _, _, rgba, _, _ = c.getCameraImage(
            cam.width,
            cam.height_px,
            view,
            self._proj,
            renderer=self.pb.ER_TINY_RENDERER,
            flags=self.pb.ER_NO_SEGMENTATION_MASK,
            **(light or {}),
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(cam.height_px, cam.width, 4)[..., :3].copy()

    @contextmanager
    def full_ground_box(self):
        """Within the block the whole ground box is drawn under the road texture and the
        frame is hidden: the plain scene, which renders the same frames at a higher cost (the
        test of the frame and the benchmark's anchor use it)."""
        c = self.client
        c.changeVisualShape(self.ground, -1, rgbaColor=GROUND_RGBA)
        for b in self.ground_frame:
            c.changeVisualShape(b, -1, rgbaColor=GROUND_RGBA[:3] + [0])
        try:
            yield self
        finally:
            c.changeVisualShape(self.ground, -1, rgbaColor=GROUND_RGBA[:3] + [0])
            for b in self.ground_frame:
                c.changeVisualShape(b, -1, rgbaColor=GROUND_RGBA)

    def close(self) -> None:
        try:
            self.client.disconnect()
        except Exception:  # already disconnected
            pass
