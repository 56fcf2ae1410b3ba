"""The ground texture of the robot world: gray road, dashed white centre marking, green grass.

Colours are chosen so the camera image resembles Gym CarRacing (road ~ (105,105,105),
grass ~ (102,204,102) with a faint checker so motion over grass is visible).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rfwm.sim_bridge.scene.road import Road

ROAD_RGB = (105, 105, 108)
MARKING_RGB = (235, 235, 235)
GRASS_RGB = (100, 190, 95)
GRASS_DARK_RGB = (88, 172, 84)


@dataclass(frozen=True)
class TextureLayout:
    """Which world rectangle the texture covers: ``origin`` (x_min, y_min) [m], ``size``
    (width, height) [m], ``pixels_per_m``."""

    origin: tuple[float, float]
    size: tuple[float, float]
    pixels_per_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return int(round(self.size[1] * self.pixels_per_m)), int(round(self.size[0] * self.pixels_per_m))


def layout_for(road: Road, margin: float = 1.5, pixels_per_m: float = 100.0) -> TextureLayout:
    lo = road.points.min(axis=0) - margin
    hi = road.points.max(axis=0) + margin
    return TextureLayout(
        origin=(float(lo[0]), float(lo[1])),
        size=(float(hi[0] - lo[0]), float(hi[1] - lo[1])),
        pixels_per_m=pixels_per_m,
    )


def render_ground(
    road: Road, layout: TextureLayout, dash_m: float = 0.12, marking_half_width: float = 0.012, checker_m: float = 0.25
) -> np.ndarray:
    """RGB texture ``(H, W, 3)`` uint8; row 0 is the *top* (max y) edge, as image files are."""
    h, w = layout.shape
    px = layout.origin[0] + (np.arange(w) + 0.5) / layout.pixels_per_m
    py = layout.origin[1] + layout.size[1] - (np.arange(h) + 0.5) / layout.pixels_per_m
    xx, yy = np.meshgrid(px, py)
    img = np.empty((h, w, 3), dtype=np.uint8)
    checker = ((np.floor(xx / checker_m) + np.floor(yy / checker_m)) % 2).astype(bool)
    img[...] = GRASS_RGB
    img[checker] = GRASS_DARK_RGB
    # distance to a densely resampled centre line (4 mm) via a k-d tree: fast and exact to < 0.1 mm
    from scipy.spatial import cKDTree

    s_dense = np.arange(0.0, road.length, 0.004)
    dense, _ = road.point_at(s_dense)
    dist, idx = cKDTree(dense).query(
        np.column_stack([xx.ravel(), yy.ravel()]), distance_upper_bound=road.half_width + 0.05
    )
    lat = np.where(np.isfinite(dist), dist, np.inf).reshape(xx.shape)
    s = s_dense[np.minimum(idx, len(s_dense) - 1)].reshape(xx.shape)
    on_road = np.abs(lat) <= road.half_width
    img[on_road] = ROAD_RGB
    marking = (np.abs(lat) <= marking_half_width) & ((s // dash_m) % 2 == 0)
    img[marking] = MARKING_RGB
    return img
