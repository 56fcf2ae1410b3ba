"""PNG figures of the scene and of channel traces (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rfwm.infra.io import save_figure
from rfwm.sim_bridge.scene.description import SceneDescription


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_scene(scene: SceneDescription, path: str | Path, title: str | None = None) -> None:
    """Top view: ground, road band and centre line, crossing markers, objects by material, APs."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 6.5))
    draw_scene(ax, scene)
    ax.set_title(title or f"scene {scene.name}: lap {scene.road.length:.1f} m")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def plot_trajectory(
    scene: SceneDescription,
    poses: np.ndarray,
    path: str | Path,
    title: str = "",
    color_by: np.ndarray | None = None,
    color_label: str = "",
) -> None:
    """The driven path ``poses`` (T, >=2) over the scene's top view, optionally coloured."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 6.5))
    draw_scene(ax, scene)
    if color_by is None:
        ax.plot(poses[:, 0], poses[:, 1], color="tab:red", lw=1.5, zorder=6, label="robot")
    else:
        sc = ax.scatter(poses[:, 0], poses[:, 1], c=color_by, s=4, cmap="viridis", zorder=6)
        fig.colorbar(sc, ax=ax, orientation="horizontal", shrink=0.6, pad=0.12, label=color_label)
    ax.scatter(poses[:1, 0], poses[:1, 1], color="k", s=30, zorder=7)
    road = scene.road
    lo, hi = road.points.min(axis=0) - 1.5, road.points.max(axis=0) + 1.5
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def draw_scene(ax, scene: SceneDescription) -> None:
    from matplotlib.patches import Polygon

    gx, gy = scene.ground_size
    ax.add_patch(
        Polygon(
            [[-gx / 2, -gy / 2], [gx / 2, -gy / 2], [gx / 2, gy / 2], [-gx / 2, gy / 2]],
            color=(0.42, 0.68, 0.35),
            alpha=0.35,
            zorder=0,
        )
    )
    road = scene.road
    pts = np.vstack([road.points, road.points[:1]])
    tangent = np.gradient(pts[:-1], axis=0)
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]]) / np.linalg.norm(tangent, axis=1, keepdims=True)
    outer = road.points - road.half_width * normal  # counter-clockwise loop: the right side is outside
    inner = road.points + road.half_width * normal
    ax.add_patch(Polygon(outer, color="0.45", zorder=1, label="road"))
    ax.add_patch(Polygon(inner, color=(0.78, 0.87, 0.74), zorder=1))
    ax.plot(pts[:, 0], pts[:, 1], color="white", lw=0.8, ls="--", zorder=2, label="centre line")
    mk, _ = road.point_at(np.asarray(scene.marker_s))
    ax.scatter(mk[:, 0], mk[:, 1], marker="|", s=60, color="gold", zorder=3, label="crossing markers")
    start, _ = road.point_at(scene.start_s)
    ax.scatter([start[0]], [start[1]], marker=">", s=80, color="k", zorder=4, label="start")
    seen = set()
    for b in scene.boxes:
        label = None if b.material in seen else b.material
        seen.add(b.material)
        ax.add_patch(
            Polygon(
                b.corners_xy(),
                closed=True,
                facecolor=b.color,
                edgecolor="r" if b.extra else "k",
                lw=1.5 if b.extra else 0.6,
                label=label,
                zorder=2,
            )
        )
    for i, ap in enumerate(scene.ap_sites):
        ax.scatter([ap.position[0]], [ap.position[1]], marker="^", s=120, color="tab:blue", edgecolor="k", zorder=5)
        ax.annotate(
            f"{i}: {ap.name} ({ap.position[2]:.1f} m)",
            ap.position[:2],
            textcoords="offset points",
            xytext=(6, -12 if ap.position[1] > 0 else 6),
            fontsize=8,
        )
    ax.set_xlim(-gx / 2, gx / 2)
    ax.set_ylim(-gy / 2, gy / 2)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_channel_trace(trace, ap_names: list[str], path: str | Path, title: str = "") -> None:
    """Site gains [dB], serving site and target power [W] against time."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True, gridspec_kw={"height_ratios": [3, 1, 2]})
    t = trace.times
    for s, name in enumerate(ap_names):
        axes[0].plot(t, trace.site_gain_db[:, s], lw=1, label=name)
    axes[0].set_ylabel("MRC gain [dB]")
    axes[0].legend(fontsize=8, ncol=len(ap_names))
    axes[0].grid(alpha=0.3)
    axes[1].step(t, trace.serving, where="post", color="k")
    axes[1].set_yticks(range(len(ap_names)))
    axes[1].set_yticklabels(ap_names, fontsize=7)
    axes[1].set_ylabel("serving")
    axes[2].semilogy(t, trace.target_power, color="tab:red", lw=1)
    axes[2].set_ylabel("target $p_t$ [W]")
    axes[2].set_xlabel("time [s]")
    axes[2].grid(alpha=0.3, which="both")
    fig.suptitle(title)
    save_figure(fig, path)
    plt.close(fig)
