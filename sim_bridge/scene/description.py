"""The one scene description from which both the radio scene (Mitsuba XML for Sionna RT) and
the robot world (PyBullet) are generated.

A scene is plain data: boxes in ITU radio materials, AP sites, the road centre line (the
reference trajectory) and its crossing markers. It round-trips through JSON
(``format: rfwm-scene/1``) and hashes to a stable SHA-256 of its canonical JSON, which keys
every cache built from it. World frame: x east, y north, z up; metres, radians.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.infra.errors import InputError
from rfwm.sim_bridge.scene.road import Road, rounded_rectangle

SCENE_FORMAT = "rfwm-scene/1"

# ITU-R P.2040 materials Sionna RT implements that the scene may use.
RADIO_MATERIALS = (
    "concrete",
    "brick",
    "wood",
    "metal",
    "glass",
    "plasterboard",
    "marble",
    "medium_dry_ground",
    "very_dry_ground",
    "wet_ground",
)


@dataclass(frozen=True)
class Box:
    """An axis-aligned (then yawed) box: ``center`` (x, y, z) and ``size`` (sx, sy, sz) in
    metres, ``yaw`` about z in radians. ``extra`` marks the scatterers only scenario E2 adds."""

    name: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    material: str
    yaw: float = 0.0
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)
    extra: bool = False

    def corners_xy(self) -> np.ndarray:
        """Footprint corners ``(4, 2)`` counter-clockwise."""
        hx, hy = self.size[0] / 2, self.size[1] / 2
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center[:2])


@dataclass(frozen=True)
class APSite:
    """An access point: array centre ``position`` (x, y, z) [m]; the array faces ``look_at``."""

    name: str
    position: tuple[float, float, float]
    look_at: tuple[float, float, float]


@dataclass(frozen=True)
class SceneDescription:
    """Everything both simulators need. ``road_points`` ``(N, 2)`` is the counter-clockwise
    centre line; ``marker_s`` are the arc lengths [m] of the virtual crossing markers."""

    name: str
    boxes: tuple[Box, ...]
    ap_sites: tuple[APSite, ...]
    road_points: tuple[tuple[float, float], ...]
    road_half_width: float
    marker_s: tuple[float, ...]
    ground_size: tuple[float, float] = (24.0, 20.0)
    ground_material: str = "medium_dry_ground"
    robot_antenna_height: float = 0.12
    start_s: float = 0.0
    format: str = SCENE_FORMAT

    def __post_init__(self):
        for b in self.boxes:
            if b.material not in RADIO_MATERIALS:
                raise InputError(
                    f"scene {self.name!r}: box {b.name!r} has material {b.material!r}; "
                    f"expected one of {', '.join(RADIO_MATERIALS)}"
                )
            if min(b.size) <= 0:
                raise InputError(f"scene {self.name!r}: box {b.name!r} has non-positive size {b.size}")
        if self.ground_material not in RADIO_MATERIALS:
            raise InputError(f"scene {self.name!r}: ground material {self.ground_material!r} unknown")
        if len(self.ap_sites) == 0:
            raise InputError(f"scene {self.name!r}: needs at least one AP site")
        names = [b.name for b in self.boxes]
        if len(set(names)) != len(names):
            raise InputError(f"scene {self.name!r}: box names must be unique")

    @property
    def road(self) -> Road:
        return Road(np.asarray(self.road_points), self.road_half_width)

    def with_extra_scatterers(self, extra: tuple[Box, ...]) -> "SceneDescription":
        return dataclasses.replace(
            self,
            name=self.name + "+scatterers",
            boxes=self.boxes + tuple(dataclasses.replace(b, extra=True) for b in extra),
        )

    def to_dict(self) -> dict:
        """Plain JSON-able data; floats are kept exactly, so a saved scene loads back equal."""
        return _plain(dataclasses.asdict(self), digits=None)

    def canonical_json(self) -> str:
        """Sorted keys, floats rounded to 1e-9 so float noise never changes the hash."""
        return json.dumps(_plain(dataclasses.asdict(self), digits=9), sort_keys=True, separators=(",", ":"))

    def hash(self) -> str:
        """SHA-256 hex digest of the canonical JSON; any change of geometry or material changes it.
        Computed once per (immutable) scene: every world rebuild asks for it."""
        digest = self.__dict__.get("_hash")
        if digest is None:
            digest = hashlib.sha256(self.canonical_json().encode()).hexdigest()
            object.__setattr__(self, "_hash", digest)
        return digest

    @classmethod
    def from_dict(cls, d: dict, where: str = "scene") -> "SceneDescription":
        if d.get("format") != SCENE_FORMAT:
            raise InputError(f"{where}: expected format {SCENE_FORMAT!r}, got {d.get('format')!r}")
        try:
            return cls(
                name=str(d["name"]),
                boxes=tuple(
                    Box(
                        name=b["name"],
                        center=_vec(b["center"], 3),
                        size=_vec(b["size"], 3),
                        material=b["material"],
                        yaw=float(b.get("yaw", 0.0)),
                        color=_vec(b.get("color", (0.6, 0.6, 0.6)), 3),
                        extra=bool(b.get("extra", False)),
                    )
                    for b in d["boxes"]
                ),
                ap_sites=tuple(
                    APSite(name=a["name"], position=_vec(a["position"], 3), look_at=_vec(a["look_at"], 3))
                    for a in d["ap_sites"]
                ),
                road_points=tuple(_vec(p, 2) for p in d["road_points"]),
                road_half_width=float(d["road_half_width"]),
                marker_s=tuple(float(s) for s in d["marker_s"]),
                ground_size=_vec(d.get("ground_size", (24.0, 20.0)), 2),
                ground_material=str(d.get("ground_material", "medium_dry_ground")),
                robot_antenna_height=float(d.get("robot_antenna_height", 0.12)),
                start_s=float(d.get("start_s", 0.0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"{where}: malformed scene description ({type(exc).__name__}: {exc})") from None

    def save(self, path: str | Path) -> None:
        from rfwm.infra.io import save_json

        save_json(Path(path), self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> "SceneDescription":
        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError:
            raise InputError(f"{p}: no such file") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{p}: not a JSON scene description ({exc})") from None
        return cls.from_dict(d, where=str(p))


def _vec(v, n: int) -> tuple[float, ...]:
    t = tuple(float(x) for x in v)
    if len(t) != n:
        raise ValueError(f"expected {n} numbers, got {len(t)}")
    return t


def _plain(obj, digits: int | None):
    if isinstance(obj, dict):
        return {k: _plain(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, digits) for v in obj]
    if isinstance(obj, float) and digits is not None:
        return round(obj, digits) + 0.0  # + 0.0 folds -0.0 into 0.0
    return obj


GRAY = (0.55, 0.55, 0.55)
BRICK = (0.62, 0.32, 0.24)
WOOD = (0.55, 0.40, 0.22)
METAL = (0.70, 0.72, 0.76)
GLASS = (0.55, 0.75, 0.85)


def default_scene() -> SceneDescription:
    """The default yard: a 25.4 m rounded-rectangle lap (9 m x 5 m, 1.5 m corners) inside a
    brick-walled 22 m x 18 m yard with a concrete building, pillars, wooden crates, a metal
    container and a glass pavilion; three AP sites at 6.8 m on the yard corners/walls."""
    pts = rounded_rectangle(9.0, 5.0, 1.5, spacing=0.05)
    road = Road(pts, 0.25)
    n_markers = 20
    marker_s = tuple(float(s) for s in (np.arange(n_markers) + 1) * road.length / n_markers)
    boxes = (
        # yard walls (brick, 3 m high, 0.25 m thick)
        Box("wall_south", (0.0, -9.0, 1.5), (22.0, 0.25, 3.0), "brick", color=BRICK),
        Box("wall_north", (0.0, 9.0, 1.5), (22.0, 0.25, 3.0), "brick", color=BRICK),
        Box("wall_west", (-11.0, 0.0, 1.5), (0.25, 18.0, 3.0), "brick", color=BRICK),
        Box("wall_east", (11.0, 0.0, 1.5), (0.25, 18.0, 3.0), "brick", color=BRICK),
        # a concrete building in the infield and one outside the lap
        Box("building_infield", (0.0, 0.0, 1.0), (3.0, 1.0, 2.0), "concrete", color=GRAY),
        Box("building_north", (-6.0, 6.2, 2.5), (5.0, 3.0, 5.0), "concrete", color=GRAY),
        # pillars
        Box("pillar_ne", (6.5, 3.8, 2.0), (0.4, 0.4, 4.0), "concrete", color=GRAY),
        Box("pillar_sw", (-6.5, -3.8, 2.0), (0.4, 0.4, 4.0), "concrete", color=GRAY),
        Box("pillar_se_metal", (6.8, -3.6, 1.5), (0.2, 0.2, 3.0), "metal", color=METAL),
        # crates and a container
        Box("crate_1", (-2.5, -4.1, 0.4), (0.8, 0.8, 0.8), "wood", yaw=0.3, color=WOOD),
        Box("crate_2", (3.0, 3.9, 0.3), (0.6, 0.6, 0.6), "wood", color=WOOD),
        Box("container", (7.5, 0.0, 1.3), (2.4, 6.0, 2.6), "metal", color=METAL),
        Box("pavilion_glass", (-8.0, -1.0, 1.5), (0.1, 4.0, 3.0), "glass", color=GLASS),
        Box("cabinet", (2.0, -6.5, 1.0), (1.2, 0.6, 2.0), "metal", color=METAL),
    )
    ap_sites = (
        APSite("ap_sw", (-10.6, -8.6, 6.8), (0.0, 0.0, 0.0)),
        APSite("ap_ne", (10.6, 8.6, 6.8), (0.0, 0.0, 0.0)),
        APSite("ap_n", (2.0, 8.6, 6.8), (2.0, 0.0, 0.0)),
    )
    return SceneDescription(
        name="yard",
        boxes=boxes,
        ap_sites=ap_sites,
        road_points=tuple(map(tuple, pts.tolist())),
        road_half_width=0.25,
        marker_s=marker_s,
        ground_size=(24.0, 20.0),
    )


def e2_extra_scatterers() -> tuple[Box, ...]:
    """Scatterers added in scenario E2, outside the drivable band but close to it."""
    return (
        Box("e2_metal_board_s", (1.0, -3.4, 0.75), (1.5, 0.05, 1.5), "metal", color=METAL),
        Box("e2_metal_board_n", (-1.5, 3.4, 0.75), (1.5, 0.05, 1.5), "metal", color=METAL),
        Box("e2_pillar_e", (5.4, 1.0, 1.0), (0.3, 0.3, 2.0), "metal", color=METAL),
        Box("e2_concrete_block_w", (-5.5, -0.8, 0.5), (0.6, 1.2, 1.0), "concrete", color=GRAY),
        Box("e2_crate_ne", (3.2, 1.4, 0.35), (0.7, 0.7, 0.7), "wood", color=WOOD),
    )
