"""User scene files: a road, objects, AP sites and the radio, written by hand in TOML (or
JSON with the same keys), read into the one :class:`SceneDescription` (PyBullet and Sionna
RT both build from it) and the :class:`RadioConfig` of its AP arrays.

Format ``rfwm-scene-file``, version 1 (every length in metres, angles in degrees)::

    format = "rfwm-scene-file"
    version = 1
    name = "yard"

    [radio]                 # optional; defaults: RadioConfig's
    carrier_hz = 2.14e9     # 0.1 to 100 GHz
    bandwidth_hz = 20e6
    subcarriers = 16

    [array]                 # the planar array every AP site carries (one array type per scene)
    rows = 2
    cols = 4
    spacing_m = 0.07        # optional: half a wavelength at the carrier
    pattern = "tr38901"     # tr38901, iso, dipole, hw_dipole

    [ground]
    size = [24.0, 20.0]     # centred on the origin
    material = "medium_dry_ground"

    [road]
    corners = [[-4.5, -2.5], [4.5, -2.5], [4.5, 2.5], [-4.5, 2.5]]  # polygon, counter-clockwise
    corner_radius = 1.5     # every corner becomes an arc of this radius
    width = 0.5
    markers = 20            # virtual crossing markers, evenly spaced
    start = 0.0             # arc length of the start, from the first edge's start

    [[objects]]             # boxes: centre, size, ITU material, yaw
    name = "wall_south"
    center = [0.0, -9.0, 1.5]
    size = [22.0, 0.25, 3.0]
    material = "brick"
    yaw_deg = 0.0
    color = [0.62, 0.32, 0.24]   # optional, the robot camera's colour

    [[ap_sites]]            # the array faces look_at, or azimuth_deg / downtilt_deg
    name = "ap_sw"
    position = [-10.6, -8.6, 6.8]
    look_at = [0.0, 0.0, 0.0]

A bad value is refused with the file, the field (``road.width``, ``objects[2].material``)
and the allowed range. The built-in yard is itself such a file (:func:`example_text`), and
reading it gives exactly :func:`rfwm.sim_bridge.scene.description.default_scene` (same hash,
so the same cached atlas).

Example::

    user = load_scene_file("hall.toml")
    user.scene.road.length, user.radio.carrier_hz
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.infra.errors import InputError
from rfwm.sim_bridge.radio.config import SPEED_OF_LIGHT, RadioConfig
from rfwm.sim_bridge.scene.description import RADIO_MATERIALS, APSite, Box, SceneDescription
from rfwm.sim_bridge.scene.examples import EXAMPLES
from rfwm.sim_bridge.scene.road import Road, corner_cuts, rounded_polygon

FILE_FORMAT = "rfwm-scene-file"
FILE_VERSION = 1
ARRAY_PATTERNS = ("tr38901", "iso", "dipole", "hw_dipole")
ROAD_SPACING_M = 0.05  # centre-line point spacing
ROAD_WIDTH_M = (0.3, 1.0)  # the robot leaves the road 0.5 m off the centre line
OBJECT_CLEARANCE_M = 0.1  # objects keep this far from the road's edge
SECTIONS = ("format", "version", "name", "radio", "array", "ground", "road", "objects", "ap_sites")


@dataclass(frozen=True)
class UserScene:
    """A scene file read: the ``scene`` both simulators use and the ``radio`` of its AP arrays."""

    scene: SceneDescription
    radio: RadioConfig
    path: Path | None = None


def load_scene_file(path: str | Path) -> UserScene:
    """Read and validate a ``.toml`` or ``.json`` scene file."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise InputError(f"{p}: no such scene file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: unreadable scene file ({type(exc).__name__})") from None
    return dataclasses.replace(parse_scene_text(text, str(p), json_=p.suffix.lower() == ".json"), path=p)


def parse_scene_text(text: str, where: str = "scene", json_: bool = False) -> UserScene:
    """A scene file's text (TOML, or JSON with ``json_``) as a :class:`UserScene`."""
    try:
        if json_:
            doc = json.loads(text)
        else:
            import tomllib

            doc = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError and JSONDecodeError are ValueErrors
        raise InputError(f"{where}: not a {'JSON' if json_ else 'TOML'} scene file ({exc})") from None
    if not isinstance(doc, dict):
        raise InputError(f"{where}: a scene file is a table of sections, got {type(doc).__name__}")
    return parse_scene(doc, where)


def parse_scene(doc: dict, where: str = "scene") -> UserScene:
    """The scene and radio of a parsed scene file (``doc``: its tables)."""
    f = _Fields(where)
    if doc.get("format") != FILE_FORMAT:
        f.fail("format", f"must be {FILE_FORMAT!r}", doc.get("format"))
    if doc.get("version") != FILE_VERSION:
        f.fail("version", f"must be {FILE_VERSION} (the version this rfwm reads)", doc.get("version"))
    f.unknown(doc, SECTIONS, "")
    radio = _radio(f, f.table(doc, "radio"), f.table(doc, "array"))
    ground = f.table(doc, "ground")
    f.unknown(ground, ("size", "material"), "ground")
    ground_size = f.vector(ground, "ground.size", 2, (2.0, 500.0), default=(24.0, 20.0))
    ground_material = f.choice(ground, "ground.material", RADIO_MATERIALS, default="medium_dry_ground")
    road_points, half_width, marker_s, start = _road(f, f.table(doc, "road", required=True), ground_size)
    road = Road(road_points, half_width)
    boxes = tuple(_box(f, o, i, road) for i, o in enumerate(f.array(doc, "objects")))
    sites = tuple(_site(f, a, i) for i, a in enumerate(f.array(doc, "ap_sites", required=True)))
    f.unique([b.name for b in boxes], "objects")
    f.unique([s.name for s in sites], "ap_sites")
    if not 1 <= len(sites) <= 8:
        f.fail("ap_sites", "must list 1 to 8 AP sites", len(sites))
    name = doc.get("name")
    if not isinstance(name, str) or not name.strip():
        f.fail("name", "must be a non-empty string", name)
    scene = SceneDescription(
        name=name.strip(),
        boxes=boxes,
        ap_sites=sites,
        road_points=tuple(map(tuple, road_points.tolist())),
        road_half_width=half_width,
        marker_s=marker_s,
        ground_size=ground_size,
        ground_material=ground_material,
        start_s=start,
    )
    return UserScene(scene, radio)


def example_text(name: str = "yard") -> str:
    """The commented TOML of a shipped example scene (``yard``: the built-in scene; ``hall``)."""
    if name not in EXAMPLES:
        raise InputError(f"--example must be one of {', '.join(EXAMPLES)}, got {name!r}")
    return EXAMPLES[name]


def write_template(path: Path, name: str = "yard") -> UserScene:
    """Write the example scene ``name`` to ``path`` (.toml) and return it as read back."""
    from rfwm.infra.io import atomic_path

    text = example_text(name)
    user = parse_scene_text(text, f"example {name}")
    with atomic_path(Path(path)) as tmp:
        tmp.write_text(text)
    return dataclasses.replace(user, path=Path(path))


# ------------------------------------------------------------------ sections


def _radio(f: "_Fields", radio: dict, array: dict) -> RadioConfig:
    f.unknown(radio, ("carrier_hz", "bandwidth_hz", "subcarriers"), "radio")
    f.unknown(array, ("rows", "cols", "spacing_m", "pattern"), "array")
    d = RadioConfig()
    carrier = f.number(radio, "radio.carrier_hz", (1e8, 1e11), d.carrier_hz)
    spacing_default = 0.5 * SPEED_OF_LIGHT / carrier
    return RadioConfig(
        carrier_hz=carrier,
        bandwidth_hz=f.number(radio, "radio.bandwidth_hz", (1e5, 4e8), d.bandwidth_hz),
        n_subcarriers=f.integer(radio, "radio.subcarriers", (1, 1024), d.n_subcarriers),
        ap_rows=f.integer(array, "array.rows", (1, 16), d.ap_rows),
        ap_cols=f.integer(array, "array.cols", (1, 16), d.ap_cols),
        ap_spacing_m=f.number(array, "array.spacing_m", (1e-3, 1.0), spacing_default),
        ap_pattern=f.choice(array, "array.pattern", ARRAY_PATTERNS, d.ap_pattern),
    )


def _road(f: "_Fields", road: dict, ground_size: tuple[float, float]):
    """(centre-line points (N, 2), half width, marker arc lengths, start arc length)."""
    f.unknown(road, ("corners", "corner_radius", "width", "markers", "start"), "road")
    corners = f.points(road, "road.corners")
    width = f.number(road, "road.width", ROAD_WIDTH_M, None)
    radius = f.number(road, "road.corner_radius", (0.5, 50.0), None)
    if _signed_area(corners) <= 0:
        f.fail(
            "road.corners", "must run counter-clockwise (the robot drives them in order)", _Said("clockwise corners")
        )
    if _self_intersecting(corners):
        f.fail("road.corners", "must outline a simple polygon (edges may not cross)", _Said("crossing edges"))
    _, cut = corner_cuts(corners, radius)
    edges = np.linalg.norm(np.roll(corners, -1, axis=0) - corners, axis=1)
    for i, edge in enumerate(edges):
        j = (i + 1) % len(corners)
        if cut[i] + cut[j] > edge + 1e-9:
            f.fail(
                "road.corner_radius",
                f"is too large for the edge from corners[{i}] to corners[{j}] ({edge:.2f} m long, the arcs "
                f"need {cut[i] + cut[j]:.2f} m); use a smaller radius or a longer edge",
                radius,
            )
    points = rounded_polygon(corners, radius, ROAD_SPACING_M)
    lo, hi = points.min(axis=0) - width, points.max(axis=0) + width
    gx, gy = ground_size
    if lo[0] < -gx / 2 or lo[1] < -gy / 2 or hi[0] > gx / 2 or hi[1] > gy / 2:
        f.fail(
            "road.corners", f"must keep the road on the ground (x in +-{gx / 2:g}, y in +-{gy / 2:g})", _Said("outside")
        )
    length = Road(points, width / 2).length
    markers = f.integer(road, "road.markers", (1, 500), 20)
    start = f.number(road, "road.start", (0.0, length), 0.0)
    marker_s = tuple(float(s) for s in (np.arange(markers) + 1) * length / markers)
    return points, width / 2, marker_s, start


def _box(f: "_Fields", o, i: int, road: Road) -> Box:
    key = f"objects[{i}]"
    if not isinstance(o, dict):
        f.fail(key, "must be a table", o)
    f.unknown(o, ("name", "center", "size", "material", "yaw_deg", "color"), key)
    box = Box(
        name=f.name(o, f"{key}.name"),
        center=f.vector(o, f"{key}.center", 3, (-1e3, 1e3)),
        size=f.vector(o, f"{key}.size", 3, (1e-3, 500.0)),
        material=f.choice(o, f"{key}.material", RADIO_MATERIALS, None),
        yaw=math.radians(f.number(o, f"{key}.yaw_deg", (-360.0, 360.0), 0.0)),
        color=f.vector(o, f"{key}.color", 3, (0.0, 1.0), default=(0.6, 0.6, 0.6)),
    )
    gap = _footprint_clearance(box, road)
    if gap < road.half_width + OBJECT_CLEARANCE_M:
        f.fail(
            key,
            f"must keep {OBJECT_CLEARANCE_M:g} m from the road's edge "
            f"({road.half_width + OBJECT_CLEARANCE_M:g} m from the centre line)",
            _Said(f"{box.name!r} at {gap:.2f} m"),
        )
    return box


def _site(f: "_Fields", a, i: int) -> APSite:
    key = f"ap_sites[{i}]"
    if not isinstance(a, dict):
        f.fail(key, "must be a table", a)
    f.unknown(a, ("name", "position", "look_at", "azimuth_deg", "downtilt_deg"), key)
    position = f.vector(a, f"{key}.position", 3, (-1e3, 1e3))
    if position[2] <= 0:
        f.fail(f"{key}.position", "must be above the ground (z > 0 m)", position[2])
    has_angles = "azimuth_deg" in a or "downtilt_deg" in a
    if ("look_at" in a) == has_angles:
        f.fail(
            key, "needs either look_at or azimuth_deg (with downtilt_deg)", _Said("both" if has_angles else "neither")
        )
    if has_angles:
        az = math.radians(f.number(a, f"{key}.azimuth_deg", (-360.0, 360.0), None))
        tilt = math.radians(f.number(a, f"{key}.downtilt_deg", (-90.0, 90.0), 0.0))
        d = (math.cos(tilt) * math.cos(az), math.cos(tilt) * math.sin(az), -math.sin(tilt))
        look_at = tuple(p + 10.0 * u for p, u in zip(position, d))
    else:
        look_at = f.vector(a, f"{key}.look_at", 3, (-1e3, 1e3))
        if np.allclose(look_at, position):
            f.fail(f"{key}.look_at", "must differ from the position", look_at)
    return APSite(f.name(a, f"{key}.name"), position, look_at)


def _footprint_clearance(box: Box, road: Road, step: float = 0.1) -> float:
    """Smallest distance [m] from the road's centre line to the box's footprint (sampled every ``step``)."""
    nx, ny = (max(int(math.ceil(s / step)), 1) + 1 for s in box.size[:2])
    u, v = np.meshgrid(np.linspace(-0.5, 0.5, nx) * box.size[0], np.linspace(-0.5, 0.5, ny) * box.size[1])
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    xy = np.stack([box.center[0] + c * u - s * v, box.center[1] + s * u + c * v], axis=-1).reshape(-1, 2)
    return float(np.abs(road.project(xy)[1]).min())


def _signed_area(p: np.ndarray) -> float:
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def _self_intersecting(p: np.ndarray) -> bool:
    n = len(p)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    for i in range(n):
        a, b = p[i], p[(i + 1) % n]
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:  # neighbours through the closing edge
                continue
            c, d = p[j], p[(j + 1) % n]
            if cross(a, b, c) * cross(a, b, d) < 0 and cross(c, d, a) * cross(c, d, b) < 0:
                return True
    return False


# ------------------------------------------------------------------ field checks


class _Said(str):
    """A description of what was found (shown without quotes in an error)."""


class _Fields:
    """Typed reads of a scene file's fields; every error names the file and the field."""

    def __init__(self, where: str):
        self.where = where

    def fail(self, field: str, rule: str, got) -> None:
        """Raise ``<file>: <field> <rule>, got <value>`` (a :class:`_Said` value is shown as it is)."""
        raise InputError(f"{self.where}: {field} {rule}, got {got if isinstance(got, _Said) else repr(got)}")

    def unknown(self, table: dict, known: tuple[str, ...], prefix: str) -> None:
        extra = sorted(set(table) - set(known))
        if extra:
            at = f"{prefix}." if prefix else ""
            raise InputError(
                f"{self.where}: {at}{extra[0]} is not a scene-file field; known{' in ' + prefix if prefix else ''}: "
                f"{', '.join(known)}"
            )

    def table(self, doc: dict, key: str, required: bool = False) -> dict:
        value = doc.get(key)
        if value is None and not required:
            return {}
        if not isinstance(value, dict):
            self.fail(key, "must be a table ([" + key + "])", _Said("nothing") if value is None else value)
        return value

    def array(self, doc: dict, key: str, required: bool = False) -> list:
        value = doc.get(key)
        if value is None and not required:
            return []
        if not isinstance(value, list) or (required and not value):
            self.fail(
                key, f"must be a non-empty array of tables ([[{key}]])", _Said("nothing") if value is None else value
            )
        return value

    def number(self, table: dict, key: str, bounds: tuple[float, float], default) -> float:
        value = table.get(key.rsplit(".", 1)[-1], default)
        lo, hi = bounds
        if value is None:
            self.fail(key, f"is required (a number in [{lo:g}, {hi:g}])", _Said("nothing"))
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(key, f"must be a number in [{lo:g}, {hi:g}]", value)
        if not lo <= value <= hi:
            self.fail(key, f"must be in [{lo:g}, {hi:g}]", value)
        return float(value)

    def integer(self, table: dict, key: str, bounds: tuple[int, int], default) -> int:
        value = table.get(key.rsplit(".", 1)[-1], default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer in [{bounds[0]}, {bounds[1]}]", value)
        if not bounds[0] <= value <= bounds[1]:
            self.fail(key, f"must be in [{bounds[0]}, {bounds[1]}]", value)
        return int(value)

    def choice(self, table: dict, key: str, choices: tuple[str, ...], default) -> str:
        value = table.get(key.rsplit(".", 1)[-1], default)
        if value not in choices:
            self.fail(key, f"must be one of {', '.join(choices)}", _Said("nothing") if value is None else value)
        return value

    def name(self, table: dict, key: str) -> str:
        value = table.get("name")
        if not isinstance(value, str) or not value.strip() or any(c in value for c in " /\\\"'<>&"):
            self.fail(key, "must be a non-empty name without spaces, slashes, quotes or <>&", value)
        return value

    def vector(self, table: dict, key: str, n: int, bounds: tuple[float, float], default=None) -> tuple:
        value = table.get(key.rsplit(".", 1)[-1], default)
        lo, hi = bounds
        ok = isinstance(value, (list, tuple)) and len(value) == n
        ok = ok and all(not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for v in value)
        if not ok:
            self.fail(key, f"must be {n} numbers in [{lo:g}, {hi:g}]", _Said("nothing") if value is None else value)
        if not all(lo <= v <= hi for v in value):
            self.fail(key, f"must hold numbers in [{lo:g}, {hi:g}]", list(value))
        return tuple(float(v) for v in value)

    def points(self, table: dict, key: str) -> np.ndarray:
        value = table.get(key.rsplit(".", 1)[-1])
        ok = isinstance(value, list) and len(value) >= 3
        ok = ok and all(isinstance(p, (list, tuple)) and len(p) == 2 for p in value)
        ok = ok and all(
            not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for p in value for v in p
        )
        if not ok:
            self.fail(key, "must be 3 or more [x, y] points", _Said("nothing") if value is None else value)
        p = np.asarray(value, dtype=np.float64)
        if np.any(np.abs(p) > 1e3):
            self.fail(key, "must hold coordinates in [-1000, 1000] m", value)
        if np.any(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1) < 1e-6):
            self.fail(key, "must not repeat a corner", value)
        return p

    def unique(self, names: list[str], key: str) -> None:
        seen = set()
        for n in names:
            if n in seen:
                self.fail(key, "names must be unique", _Said(f"{n!r} twice"))
            seen.add(n)
