"""Closed road centre lines: construction, arc length and projection of a position onto them.

All lengths are metres, angles radians, positions ``(x, y)`` in the world frame (z up).
"""

from __future__ import annotations

import numpy as np
from numba import njit


def rounded_rectangle(
    length: float, width: float, corner_radius: float, spacing: float = 0.05, center: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Counter-clockwise centre line of a rounded rectangle, ``(N, 2)`` float64, not closed
    (the last point does not repeat the first). ``spacing`` is the target point spacing."""
    if not (0 < corner_radius <= min(length, width) / 2):
        raise ValueError(f"corner_radius must be in (0, {min(length, width) / 2}], got {corner_radius}")
    hx, hy, r = length / 2 - corner_radius, width / 2 - corner_radius, corner_radius
    pieces = []
    # Walk: bottom edge (left->right), bottom-right arc, right edge, ... counter-clockwise.
    corners = [(hx, -hy, -np.pi / 2), (hx, hy, 0.0), (-hx, hy, np.pi / 2), (-hx, -hy, np.pi)]
    starts = [(-hx, -hy - r), (hx + r, -hy), (hx, hy + r), (-hx - r, hy)]
    ends = [(hx, -hy - r), (hx + r, hy), (-hx, hy + r), (-hx - r, -hy)]
    for (cx, cy, a0), p0, p1 in zip(corners, starts, ends):
        seg = np.asarray(p1) - np.asarray(p0)
        n = max(int(np.ceil(np.linalg.norm(seg) / spacing)), 1)
        t = np.arange(n) / n
        pieces.append(np.asarray(p0) + t[:, None] * seg)
        m = max(int(np.ceil(r * np.pi / 2 / spacing)), 1)
        a = a0 + np.arange(m) / m * (np.pi / 2)
        pieces.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1))
    return np.concatenate(pieces) + np.asarray(center, dtype=float)


def corner_cuts(corners: np.ndarray, corner_radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Signed turn angle ``(N,)`` [rad, counter-clockwise positive] at each corner of the
    closed polygon ``corners`` ``(N, 2)`` and the distance ``(N,)`` [m] its arc of
    ``corner_radius`` cuts back along both edges (``r tan(|turn| / 2)``)."""
    p = np.asarray(corners, dtype=np.float64)
    u_in = p - np.roll(p, 1, axis=0)
    u_out = np.roll(p, -1, axis=0) - p
    u_in /= np.linalg.norm(u_in, axis=1, keepdims=True)
    u_out /= np.linalg.norm(u_out, axis=1, keepdims=True)
    cross = u_in[:, 0] * u_out[:, 1] - u_in[:, 1] * u_out[:, 0]
    turn = np.arctan2(cross, np.sum(u_in * u_out, axis=1))
    # r tan(t/2) written as r sin t / (1 + cos t): exact for right angles (tan(pi/4) is not 1.0 in floats)
    return turn, corner_radius * np.sin(np.abs(turn)) / (1.0 + np.cos(turn))


def rounded_polygon(corners: np.ndarray, corner_radius: float, spacing: float = 0.05) -> np.ndarray:
    """Counter-clockwise centre line ``(N, 2)`` of the closed polygon ``corners`` ``(C, 2)``
    with every corner replaced by a circular arc of ``corner_radius``: the edge from corner 0
    to corner 1 first, the arc at corner 0 last (not closed). Points every ``spacing`` m at
    most. The rectangle's corners with a 1.5 m radius give :func:`rounded_rectangle`'s lap.

    Example::

        rounded_polygon([(-4.5, -2.5), (4.5, -2.5), (4.5, 2.5), (-4.5, 2.5)], 1.5)   # the yard's lap
    """
    p = np.asarray(corners, dtype=np.float64)
    turn, cut = corner_cuts(p, corner_radius)
    n = len(p)
    pieces = []
    for i in range(n):
        j = (i + 1) % n
        u = (p[j] - p[i]) / np.linalg.norm(p[j] - p[i])
        start, end = p[i] + cut[i] * u, p[j] - cut[j] * u
        seg = end - start
        m = max(int(np.ceil(np.linalg.norm(seg) / spacing)), 1)
        pieces.append(start + (np.arange(m) / m)[:, None] * seg)
        if cut[j] > 0:
            left = np.array([-u[1], u[0]]) * np.sign(turn[j])  # towards the arc's centre
            centre = end + corner_radius * left
            a0 = np.arctan2(end[1] - centre[1], end[0] - centre[0])
            k = max(int(np.ceil(corner_radius * abs(turn[j]) / spacing)), 1)
            a = a0 + np.arange(k) / k * turn[j]
            pieces.append(np.stack([centre[0] + corner_radius * np.cos(a), centre[1] + corner_radius * np.sin(a)], 1))
    return np.concatenate(pieces)


class Road:
    """A closed polyline centre line with arc-length lookups.

    ``points``: ``(N, 2)`` vertices, counter-clockwise, not repeating the first point.
    """

    def __init__(self, points: np.ndarray, half_width: float):
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
            raise ValueError(f"road centre line must be (N>=3, 2), got {pts.shape}")
        self.points = pts
        self.half_width = float(half_width)
        self._seg = np.roll(pts, -1, axis=0) - pts  # (N, 2) segment vectors
        self._seg_len = np.linalg.norm(self._seg, axis=1)
        self.cum_length = np.concatenate([[0.0], np.cumsum(self._seg_len)])  # (N+1,)
        self.length = float(self.cum_length[-1])

    def point_at(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Position ``(..., 2)`` and unit tangent heading ``(...)`` [rad] at arc length ``s`` (mod lap)."""
        s = np.mod(np.asarray(s, dtype=np.float64), self.length)
        i = np.clip(np.searchsorted(self.cum_length, s, side="right") - 1, 0, len(self.points) - 1)
        frac = (s - self.cum_length[i]) / self._seg_len[i]
        pos = self.points[i] + frac[..., None] * self._seg[i]
        heading = np.arctan2(self._seg[i, 1], self._seg[i, 0])
        return pos, heading

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length ``(...)`` of the closest centre-line point and the signed lateral offset
        ``(...)`` [m] (positive to the left of the driving direction) for positions ``(..., 2)``."""
        xy = np.asarray(xy, dtype=np.float64)
        flat = np.ascontiguousarray(xy.reshape(-1, 2))
        s = np.empty(flat.shape[0])
        lateral = np.empty(flat.shape[0])
        _project_kernel(flat, self.points, self._seg, self._seg_len, self.cum_length, s, lateral)
        return s.reshape(xy.shape[:-1]), lateral.reshape(xy.shape[:-1])


@njit(cache=True, nogil=True)
def _project_kernel(xy, points, seg, seg_len, cum_length, s_out, lateral_out):
    """Closest point of the closed polyline to each of ``xy`` (M, 2): the first segment with
    the smallest squared distance, the point clamped to the segment (repeated vertices,
    i.e. zero-length segments, are handled). Writes the arc length
    ``s_out`` (M,) and the signed lateral offset ``lateral_out`` (M,) [m]."""
    n = points.shape[0]
    for i in range(xy.shape[0]):
        px = xy[i, 0]
        py = xy[i, 1]
        best = np.inf
        bj = 0
        bt = 0.0
        for j in range(n):
            sx = seg[j, 0]
            sy = seg[j, 1]
            l2 = seg_len[j] * seg_len[j]
            t = 0.0  # a zero-length segment is its vertex
            if l2 > 0.0:
                t = ((px - points[j, 0]) * sx + (py - points[j, 1]) * sy) / l2
                t = min(max(t, 0.0), 1.0)
            dx = px - (points[j, 0] + t * sx)
            dy = py - (points[j, 1] + t * sy)
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
                bj = j
                bt = t
        s_out[i] = cum_length[bj] + bt * seg_len[bj]
        rx = px - (points[bj, 0] + bt * seg[bj, 0])
        ry = py - (points[bj, 1] + bt * seg[bj, 1])
        cross = seg[bj, 0] * ry - seg[bj, 1] * rx
        sign = 1.0 if cross > 0 else (-1.0 if cross < 0 else 0.0)
        lateral_out[i] = sign * np.sqrt(best)
