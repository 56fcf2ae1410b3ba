"""The JetBot-like differential-drive robot: URDF, kinematic limits and the action mapping.

Discrete actions follow Gym CarRacing: 0 coast, 1 steer right, 2 steer left,
3 accelerate, 4 brake. They drive a commanded (v, omega) that changes smoothly:
acceleration, braking, coasting drag and steering rate are all bounded, so the mapping
M(a_t) -> (v_t, omega_t) is physically feasible for the wheel motors.
"""

from __future__ import annotations

from dataclasses import dataclass

COAST, STEER_RIGHT, STEER_LEFT, ACCELERATE, BRAKE = range(5)
ACTION_NAMES = ("coast", "steer right", "steer left", "accelerate", "brake")


@dataclass(frozen=True)
class RobotConfig:
    """Geometry [m], mass [kg] and the command limits [m/s, m/s^2, rad/s, rad/s^2]."""

    wheel_separation: float = 0.16
    wheel_diameter: float = 0.066
    chassis_size: tuple[float, float, float] = (0.14, 0.10, 0.05)
    chassis_mass: float = 0.6
    wheel_mass: float = 0.05
    caster_radius: float = 0.0165
    v_max: float = 0.5
    accel: float = 0.6
    brake_decel: float = 1.2
    coast_decel: float = 0.15
    omega_max: float = 1.8
    steer_rate: float = 8.0
    wheel_force: float = 2.0

    @property
    def wheel_radius(self) -> float:
        return self.wheel_diameter / 2


def _clip(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` for finite scalars, without numpy's per-call overhead."""
    return min(max(float(x), lo), hi)


class CommandFilter:
    """Smooth, rate-limited (v, omega) commands from discrete or continuous requests."""

    def __init__(self, config: RobotConfig, dt: float):
        self.cfg, self.dt = config, dt
        self.v = 0.0
        self.omega = 0.0

    def reset(self) -> None:
        self.v = self.omega = 0.0

    def _steer_towards(self, target: float) -> None:
        step = self.cfg.steer_rate * self.dt
        self.omega += _clip(target - self.omega, -step, step)

    def discrete(self, action: int) -> tuple[float, float]:
        c, dt = self.cfg, self.dt
        if action == ACCELERATE:
            self.v = min(self.v + c.accel * dt, c.v_max)
        elif action == BRAKE:
            self.v = max(self.v - c.brake_decel * dt, 0.0)
        else:
            self.v = max(self.v - c.coast_decel * dt, 0.0)
        target = {STEER_RIGHT: -c.omega_max, STEER_LEFT: c.omega_max}.get(int(action), 0.0)
        self._steer_towards(target)
        return self.v, self.omega

    def continuous(self, v: float, omega: float) -> tuple[float, float]:
        """Track a requested (v, omega) within the same acceleration and steering-rate limits."""
        c, dt = self.cfg, self.dt
        v = _clip(v, 0.0, c.v_max)
        self.v += _clip(v - self.v, -c.brake_decel * dt, c.accel * dt)
        self._steer_towards(_clip(omega, -c.omega_max, c.omega_max))
        return self.v, self.omega


def wheel_speeds(v: float, omega: float, config: RobotConfig) -> tuple[float, float]:
    """(left, right) wheel angular velocities [rad/s] for body (v, omega)."""
    half = config.wheel_separation / 2
    return (v - omega * half) / config.wheel_radius, (v + omega * half) / config.wheel_radius


def robot_urdf(config: RobotConfig) -> str:
    """URDF text: chassis (base), two driven wheels on continuous joints, a passive caster."""
    c = config
    lx, ly, lz = c.chassis_size
    r = c.wheel_radius
    base_z = r  # chassis centre at axle height; the caster's bottom touches the ground
    caster_z = -(base_z - c.caster_radius)
    wheel_y = c.wheel_separation / 2

    def inertia_box(m, x, y, z):
        return (
            f'<inertia ixx="{m * (y * y + z * z) / 12:.6g}" iyy="{m * (x * x + z * z) / 12:.6g}" '
            f'izz="{m * (x * x + y * y) / 12:.6g}" ixy="0" ixz="0" iyz="0"/>'
        )

    def wheel(name, y):
        return f"""
  <link name="{name}">
    <visual><origin rpy="1.5708 0 0"/><geometry><cylinder radius="{r}" length="0.02"/></geometry>
      <material name="black"><color rgba="0.1 0.1 0.1 1"/></material></visual>
    <collision><origin rpy="1.5708 0 0"/><geometry><cylinder radius="{r}" length="0.02"/></geometry></collision>
    <inertial><mass value="{c.wheel_mass}"/>{inertia_box(c.wheel_mass, 2 * r, 0.02, 2 * r)}</inertial>
  </link>
  <joint name="{name}_joint" type="continuous">
    <parent link="chassis"/><child link="{name}"/>
    <origin xyz="0.02 {y} 0"/><axis xyz="0 1 0"/>
  </joint>"""

    return f"""<?xml version="1.0"?>
<robot name="jetbot_like">
  <link name="chassis">
    <visual><origin xyz="0 0 {lz / 2 - 0.005}"/><geometry><box size="{lx} {ly} {lz}"/></geometry>
      <material name="green"><color rgba="0.15 0.45 0.2 1"/></material></visual>
    <collision><origin xyz="0 0 {lz / 2 - 0.005}"/><geometry><box size="{lx} {ly} {lz}"/></geometry></collision>
    <inertial><origin xyz="0 0 0"/><mass value="{c.chassis_mass}"/>{inertia_box(c.chassis_mass, lx, ly, lz)}</inertial>
  </link>{wheel("left_wheel", wheel_y)}{wheel("right_wheel", -wheel_y)}
  <link name="caster">
    <visual><geometry><sphere radius="{c.caster_radius}"/></geometry></visual>
    <collision><geometry><sphere radius="{c.caster_radius}"/></geometry></collision>
    <inertial><mass value="0.01"/><inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="caster_joint" type="fixed">
    <parent link="chassis"/><child link="caster"/><origin xyz="-0.05 0 {caster_z}"/>
  </joint>
</robot>
"""
