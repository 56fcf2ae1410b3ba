"""Path-set boundaries of the atlas, on a small real Sionna RT scene: one AP, a metal block whose
vertical edge shadows the line of sight along y = 0.15 m, and a metal wall whose reflection
reaches the shadow. Nodes lie at y = 0.10 and 0.25 m, so positions just behind the shadow edge
have their nearest node in the light."""

import numpy as np
import pytest

from rfwm.sim_bridge.radio.atlas import ChannelAtlas, GridConfig, build_atlas
from rfwm.sim_bridge.radio.config import RadioConfig, SolverConfig
from rfwm.sim_bridge.radio.ray_tracing import RayTracer, csi_from_paths
from rfwm.sim_bridge.scene.description import APSite, Box, SceneDescription

SCENE = SceneDescription(
    name="shadow-edge",
    boxes=(
        Box("block", (2.0, 0.45, 1.0), (0.2, 0.6, 2.0), "metal"),  # its edge x in [1.9, 2.1], y = 0.15
        Box("wall", (1.0, -1.6, 1.0), (8.0, 0.2, 2.0), "metal"),
    ),
    ap_sites=(APSite("ap", (4.0, 0.15, 2.0), (0.0, 0.15, 0.0)),),
    road_points=((0.0, 0.0), (0.3, 0.0), (0.3, 0.3), (0.0, 0.3)),
    road_half_width=0.05,
    marker_s=(0.0,),
    ground_size=(10.0, 6.0),
)
RADIO = RadioConfig()
SOLVER = SolverConfig(max_depth=1, samples_per_src=20_000)
GRID = GridConfig(spacing=0.15, band_half_width=0.2)
SHADOW_Y = 0.15  # the AP and the block's edge share y, so the LoS shadow edge is the line y = 0.15


def nmse_db(est, ref):
    return 10 * np.log10(np.sum(np.abs(est - ref) ** 2, axis=(-2, -1)) / np.sum(np.abs(ref) ** 2, axis=(-2, -1)))


@pytest.fixture(scope="module")
def atlas():
    return build_atlas(SCENE, RADIO, SOLVER, GRID)


@pytest.mark.slow
def test_shadow_edge_is_located_and_crossing_poses_are_right(atlas, tmp_path):
    b = atlas.boundary
    assert atlas.n_boundary_cells >= 2 and atlas.meta["n_boundary_solves"] > 0
    lines = b["e_line"][~np.isnan(b["e_line"][:, 0]) & (np.abs(b["e_line"][:, 1]) > 0.99)]
    assert len(lines) > 0
    # a line a x + b y + c = 0 with b ~ -1: y = c (the lit side y < 0.15 positive)
    np.testing.assert_allclose(lines[:, 2] / -lines[:, 1], SHADOW_Y, atol=3e-3)
    assert np.all(lines[:, 1] < 0)

    # just behind the edge (nearest node y = 0.10, in the light), just before it, and away from it
    xy = np.array([[0.10, 0.16], [0.20, 0.17], [0.05, 0.14], [0.22, 0.30]])
    table = RayTracer(SCENE, RADIO, SOLVER).solve(np.column_stack([xy, np.full(len(xy), SCENE.robot_antenna_height)]))
    ref = csi_from_paths(table, RADIO)
    got = atlas.csi(xy)
    old = atlas.without_boundaries().csi(xy)
    assert np.all(nmse_db(got, ref) <= -20), nmse_db(got, ref)
    assert np.all(nmse_db(old[:2], ref[:2]) > -10), nmse_db(old, ref)  # the nearest node still sees the AP
    for i in range(len(xy)):
        np.testing.assert_array_equal(atlas.csi(xy[i]), got[i])

    atlas.save(tmp_path / "a.npz")
    back = ChannelAtlas.load(tmp_path / "a.npz")
    np.testing.assert_array_equal(back.csi(xy), got)
