"""Real Sionna RT ray tracing on a coarse grid: atlas vs direct solves, scenarios, caching, CLI."""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner

from rfwm.cli.main import main
from rfwm.experiments.scenarios import get_scenario
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.sim_bridge.radio._atlas_kernels import SPEED_OF_LIGHT, corrected_csi
from rfwm.sim_bridge.radio.atlas import ChannelAtlas, GridConfig, atlas_key, get_atlas, grid_nodes, list_cached
from rfwm.sim_bridge.radio.channel import channel_trace, reference_drive
from rfwm.sim_bridge.radio.config import SolverConfig
from rfwm.sim_bridge.radio.ray_tracing import RayTracer, csi_from_paths

GRID = GridConfig(spacing=0.4)
SOLVER = SolverConfig()


def nmse(est, ref):
    return np.sum(np.abs(est - ref) ** 2, axis=(-2, -1)) / np.sum(np.abs(ref) ** 2, axis=(-2, -1)) + 1e-30


@pytest.fixture(scope="module")
def e1(cache):
    sc = get_scenario("E1")
    atlas, built = get_atlas(sc.scene, sc.radio, SOLVER, GRID)
    assert built
    return sc, atlas


@pytest.fixture(scope="module")
def tracer_e1(e1):
    sc, _ = e1
    return RayTracer(sc.scene, sc.radio, SOLVER)


def test_kernel_matches_numpy_image_source_reference(rng):
    s_, m_, p_, k_ = 3, 8, 7, 16
    node = np.array([1.0, -2.0, 0.12])
    a = (rng.normal(size=(s_, m_, p_)) + 1j * rng.normal(size=(s_, m_, p_))).astype(np.complex64) * 1e-3
    tau = rng.uniform(20, 60, size=(s_, p_)) / SPEED_OF_LIGHT
    doa = rng.normal(size=(s_, p_, 3))
    doa = (doa / np.linalg.norm(doa, axis=-1, keepdims=True)).astype(np.float32)
    n_valid = np.array([7, 4, 0], dtype=np.int32)
    f0, df = 2.14e9 - 7.5 * 1.25e6, 1.25e6
    for q in (node, node + [0.05, -0.03, 0.0], node + rng.normal(size=3) * 0.1):
        got = corrected_csi(node, a, tau, doa, n_valid, q, f0, df, np.empty((s_, m_, k_), np.complex64))
        src = node + tau[..., None] * SPEED_OF_LIGHT * doa.astype(np.float64)  # image sources
        new_len = np.linalg.norm(src - q, axis=-1)
        f = f0 + df * np.arange(k_)
        coef = a * (tau * SPEED_OF_LIGHT / new_len)[:, None, :]
        ph = np.exp(-2j * np.pi * (new_len / SPEED_OF_LIGHT)[..., None] * f)
        mask = np.arange(p_)[None, :] < n_valid[:, None]
        ref = np.einsum("smp,spk->smk", coef, np.where(mask[..., None], ph, 0))
        np.testing.assert_allclose(got, ref, rtol=2e-5, atol=1e-9)


def test_grid_covers_the_band(e1):
    sc, atlas = e1
    origin, shape, ij = grid_nodes(sc.scene, GRID)
    assert len(ij) == atlas.n_nodes
    _, lat = sc.scene.road.project(atlas.node_pos[:, :2])
    assert np.all(np.abs(lat) <= GRID.band_half_width + GRID.spacing + 1e-9)
    # every point of the road is within one cell diagonal of its nearest node
    xy, _ = sc.scene.road.point_at(np.linspace(0, sc.scene.road.length, 300))
    d = np.linalg.norm(atlas.node_pos[atlas.nearest_node(xy), :2] - xy, axis=1)
    assert d.max() <= GRID.spacing * np.sqrt(2) / 2 + 1e-9


def test_atlas_equals_direct_solve_on_nodes(e1, tracer_e1):
    sc, atlas = e1
    nodes = np.linspace(0, atlas.n_nodes - 1, 6).astype(int)
    ref = csi_from_paths(tracer_e1.solve(atlas.node_pos[nodes]), sc.radio)
    got = atlas.csi(atlas.node_pos[nodes, :2])
    assert got.shape == (6, 3, 8, 16) and got.dtype == np.complex64
    err_db = 10 * np.log10(nmse(got, ref))
    # same positions, same solver: equal up to float32 noise, except where the batched and the
    # single solve's ray sampling find a different weak path
    assert np.median(err_db) < -60 and np.all(err_db < -20)


def test_atlas_off_grid_accuracy(e1, tracer_e1, rng):
    sc, atlas = e1
    nodes = rng.choice(atlas.n_nodes, 10, replace=False)
    ang = rng.uniform(0, 2 * np.pi, 10)
    xy = atlas.node_pos[nodes, :2] + 0.04 * np.column_stack([np.cos(ang), np.sin(ang)])
    ref = csi_from_paths(tracer_e1.solve(np.column_stack([xy, np.full(10, 0.12)])), sc.radio)
    err_db = 10 * np.log10(nmse(atlas.csi(xy), ref))
    assert np.median(err_db) <= -25
    # the correction matters: uncorrected nearest-node CSI is far worse
    raw = atlas.csi(atlas.node_pos[atlas.nearest_node(xy), :2])
    assert np.median(10 * np.log10(nmse(raw, ref))) > np.median(err_db) + 10


def test_cache_hit_and_material_change_rebuilds(e1):
    sc, atlas = e1
    again, built = get_atlas(sc.scene, sc.radio, SOLVER, GRID)
    assert not built
    np.testing.assert_array_equal(again.a, atlas.a)
    xy = atlas.node_pos[:5, :2] + 0.03
    np.testing.assert_array_equal(again.csi(xy), atlas.csi(xy))
    boxes = tuple(
        dataclasses.replace(b, material="metal") if b.name == "building_infield" else b for b in sc.scene.boxes
    )
    metal = dataclasses.replace(sc.scene, boxes=boxes)
    assert atlas_key(metal, sc.radio, SOLVER, GRID) != atlas.meta["key"]
    rebuilt, built = get_atlas(metal, sc.radio, SOLVER, GRID)
    assert built and rebuilt.meta["key"] != atlas.meta["key"]
    assert {e["key"] for e in list_cached()} >= {atlas.meta["key"], rebuilt.meta["key"]}


def test_corrupt_cache_entry_is_rebuilt(e1, cache):
    sc, _ = e1
    grid = dataclasses.replace(GRID, spacing=0.8)
    atlas, built = get_atlas(sc.scene, sc.radio, SOLVER, grid)
    path = cache / "atlas" / f"{atlas.meta['key']}.npz"
    path.write_bytes(b"garbage")
    again, built = get_atlas(sc.scene, sc.radio, SOLVER, grid)
    assert built and again.n_nodes == atlas.n_nodes


def test_e4_carrier_changes_the_csi(e1):
    sc, atlas = e1
    e4 = get_scenario("E4")
    a19, _ = get_atlas(e4.scene, e4.radio, SOLVER, GRID)
    assert a19.meta["key"] != atlas.meta["key"]
    xy = atlas.node_pos[::7, :2]
    assert np.median(10 * np.log10(nmse(a19.csi(xy), atlas.csi(xy)))) > -3


def test_e2_adds_paths(e1):
    sc, atlas = e1
    e2 = get_scenario("E2")
    a2, _ = get_atlas(e2.scene, e2.radio, SOLVER, GRID)
    np.testing.assert_allclose(a2.node_pos, atlas.node_pos)
    new_path_nodes = 0
    for g in range(atlas.n_nodes):
        for s in range(3):
            l1 = atlas.tau[g, s, : atlas.n_valid[g, s]] * SPEED_OF_LIGHT
            l2 = a2.tau[g, s, : a2.n_valid[g, s]] * SPEED_OF_LIGHT
            if any(np.min(np.abs(l1 - x), initial=np.inf) > 0.01 for x in l2):
                new_path_nodes += 1
                break
    # the extra scatterers create new reflections along much of the lap (and shadow some others)
    assert new_path_nodes > 0.2 * atlas.n_nodes
    xy = atlas.node_pos[:, :2]
    assert np.median(10 * np.log10(nmse(a2.csi(xy), atlas.csi(xy)))) > -30


def test_e3_hands_over_and_e1_does_not(e1):
    sc, atlas = e1
    times, poses = reference_drive(sc.scene.road, 0.4)
    tr1 = channel_trace(atlas, sc, times, poses)
    tr3 = channel_trace(atlas, get_scenario("E3"), times, poses)
    assert np.all(tr1.serving == tr1.serving[0])
    assert np.count_nonzero(np.diff(tr3.serving)) >= 1
    np.testing.assert_array_equal(tr1.csi, tr3.csi)
    # serving the strongest site needs less power than the fixed site on most of the lap
    assert np.median(tr3.target_power) < np.median(tr1.target_power)


def test_single_and_batch_queries_agree(e1):
    sc, atlas = e1
    xy = atlas.node_pos[:20, :2] + 0.02
    batch = atlas.csi(xy)
    for i in range(20):
        np.testing.assert_array_equal(atlas.csi(xy[i]), batch[i])


def test_atlas_file_round_trip_and_corrupt_load(e1, tmp_path):
    sc, atlas = e1
    atlas.save(tmp_path / "a.npz")
    back = ChannelAtlas.load(tmp_path / "a.npz")
    assert back.meta == atlas.meta
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04junk")
    from rfwm.infra.errors import InputError

    with pytest.raises(InputError, match="bad.npz"):
        ChannelAtlas.load(tmp_path / "bad.npz")


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_cli_channel_feeds_the_representations(e1, cache, tmp_path):
    out = tmp_path / "csi.npz"
    res = run(
        "channel",
        "--scenario",
        "E1",
        "--laps",
        0.25,
        "--spacing",
        GRID.spacing,
        "-o",
        out,
        "--plot",
        tmp_path / "ch.png",
        "--cache-dir",
        cache,
    )
    assert res.exit_code == 0, res.output
    with np.load(out, allow_pickle=False) as z:
        assert z["csi"].shape[1:] == (3, 8, 16) and z["csi"].dtype == np.complex64
        n = z["csi"].shape[0]
        assert z["poses"].shape == (n, 3) and z["times"].shape == (n,) and z["target_power"].shape == (n,)
        assert np.all((z["target_power"] >= 0.005) & (z["target_power"] <= 1.0))
        np.testing.assert_allclose(np.diff(z["times"]), CONTROL_STEP_S)
    side = json.loads((tmp_path / "csi.json").read_text())
    assert side["params"]["scenario"]["name"] == "E1" and not side["results"]["atlas_built"]
    assert (tmp_path / "ch.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    spec = tmp_path / "spec.npy"
    res = run("spectrogram", out, "-o", spec, "--window-length", 64, "--segment-length", 16, "--stride", 8)
    assert res.exit_code == 0, res.output
    assert np.load(spec).ndim == 3


def test_cli_errors_are_one_line(cache, tmp_path):
    res = run("channel", "--scenario", "E7", "-o", tmp_path / "x.npz")
    assert res.exit_code == 2 and "valid scenarios: E1, E2, E3, E4" in res.output
    res = run("channel", "--scenario", "E4", "--carrier", "5e9", "-o", tmp_path / "x.npz")
    assert res.exit_code == 2 and "1.9 GHz" in res.output
    res = run("channel", "-o", tmp_path / "x.csv")
    assert res.exit_code == 2 and ".npz" in res.output
    res = run("channel", "--speed", "-1", "-o", tmp_path / "x.npz", "--spacing", GRID.spacing)
    assert res.exit_code == 2 and "speed" in res.output
    res = run("channel", "-o", tmp_path / "x.npz", "--spacing", "0")
    assert res.exit_code == 2 and "spacing" in res.output
    res = run("collect", "-o", tmp_path / "d", "--spacing", "-3")
    assert res.exit_code == 2 and "spacing" in res.output
    assert not (tmp_path / "x.npz").exists()


def test_cli_scene_and_atlas_info(e1, cache, tmp_path):
    res = run(
        "scene",
        "--scenario",
        "E2",
        "--plot",
        tmp_path / "s.png",
        "-o",
        tmp_path / "s.json",
        "--export-xml",
        tmp_path / "xml",
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "s.png").exists() and (tmp_path / "xml" / "scene.xml").exists()
    assert json.loads((tmp_path / "s.json").read_text())["format"] == "rfwm-scene/1"
    res = run("atlas", "info", "--cache-dir", cache)
    assert res.exit_code == 0 and e1[1].meta["key"][:12] in res.output
    res = run("atlas", "build", "--scenario", "E1", "--spacing", GRID.spacing, "--cache-dir", cache)
    assert res.exit_code == 0 and "already cached" in res.output
    for cmd in (["scene"], ["channel"], ["atlas"], ["atlas", "build"], ["atlas", "info"]):
        res = run(*cmd, "--help")
        assert res.exit_code == 0 and "Example" in res.output


def test_atlas_build_is_reproducible_and_finds_every_path(e1, tracer_e1):
    """Two builds of the same inputs give the same atlas to the bit (one Dr.Jit thread), and
    a solve of the default batch size finds the paths that 10 receivers per call find (with
    500 receivers a call, Sionna's candidate buffer overflowed and dropped ~1.5 % of the
    paths, which ones depending on thread timing). Which receivers share a call can still
    change a path now and then (a Sionna RT limitation), so the atlas itself is only
    compared with itself."""
    from rfwm.sim_bridge.radio.atlas import build_atlas

    sc, atlas = e1
    grid = dataclasses.replace(GRID, spacing=2.0)
    first = build_atlas(sc.scene, sc.radio, SOLVER, grid)
    second = build_atlas(sc.scene, sc.radio, SOLVER, grid)
    assert first.n_nodes > 5
    for field in ("node_pos", "a", "tau", "doa", "n_valid"):
        np.testing.assert_array_equal(getattr(first, field), getattr(second, field), err_msg=field)
    few = tracer_e1.solve(atlas.node_pos[:50], chunk=10)
    batched = tracer_e1.solve(atlas.node_pos[:50])
    np.testing.assert_array_equal(few.valid.sum(axis=-1), batched.valid.sum(axis=-1))
    np.testing.assert_allclose(
        csi_from_paths(batched, sc.radio),
        csi_from_paths(few, sc.radio),
        rtol=0,
        atol=1e-5 * float(np.abs(csi_from_paths(few, sc.radio)).max()),
    )
