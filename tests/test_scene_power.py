"""Scene description, road geometry, Mitsuba export, LLVM discovery and the target-power formula
(no ray tracing here; see test_channel.py)."""

import dataclasses
import json
import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from rfwm.experiments.scenarios import SCENARIO_NAMES, get_scenario
from rfwm.infra.errors import InputError
from rfwm.link.model import downlink_latency_s, uplink
from rfwm.link.power import (
    PowerConfig,
    mrc_gains,
    required_power,
    required_power_from_gains,
    select_serving,
    site_gains_db,
    site_gains_db_from_gains,
    target_power,
    uplink_rate,
)
from rfwm.sim_bridge.radio import drjit_setup
from rfwm.sim_bridge.radio.mitsuba_export import box_mesh, export_mitsuba
from rfwm.sim_bridge.scene.description import Box, SceneDescription, default_scene
from rfwm.sim_bridge.scene.road import Road, rounded_rectangle


def test_default_scene_matches_the_brief():
    sc = default_scene()
    assert 20.0 <= sc.road.length <= 30.0
    assert len(sc.ap_sites) == 3 and all(abs(ap.position[2] - 6.8) < 1e-9 for ap in sc.ap_sites)
    assert sc.robot_antenna_height == pytest.approx(0.12)
    assert {"concrete", "brick", "wood", "metal", "glass"} <= {b.material for b in sc.boxes}


def test_objects_keep_clear_of_the_drivable_band():
    for name in SCENARIO_NAMES:
        sc = get_scenario(name).scene
        road = sc.road
        for b in sc.boxes:
            # sample the footprint densely and require > 0.55 m from the centre line
            c = b.corners_xy()
            edges = [c[i] + t * (c[(i + 1) % 4] - c[i]) for i in range(4) for t in np.linspace(0, 1, 30)]
            _, lat = road.project(np.asarray(edges))
            assert np.min(np.abs(lat)) > 0.55, (name, b.name)


def test_scene_json_round_trip_and_hash(tmp_path):
    sc = default_scene()
    p = tmp_path / "scene.json"
    sc.save(p)
    back = SceneDescription.load(p)
    assert back == sc and back.hash() == sc.hash()
    changed = dataclasses.replace(sc, boxes=(dataclasses.replace(sc.boxes[0], material="concrete"),) + sc.boxes[1:])
    assert changed.hash() != sc.hash()
    assert get_scenario("E2").scene.hash() != sc.hash()
    # the digest is kept on the (immutable) scene after the first call, equal to a fresh one
    fresh = SceneDescription.from_dict(sc.to_dict())
    assert sc.hash() == sc.hash() == fresh.hash() and "_hash" in sc.__dict__
    assert dataclasses.replace(sc, name="other").hash() != sc.hash()


def test_scene_rejects_bad_descriptions(tmp_path):
    with pytest.raises(InputError, match="material"):
        dataclasses.replace(default_scene(), boxes=(Box("x", (0, 0, 1), (1, 1, 1), "cheese"),))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="bad.json"):
        SceneDescription.load(bad)
    d = default_scene().to_dict()
    d["format"] = "other/9"
    bad.write_text(json.dumps(d))
    with pytest.raises(InputError, match="format"):
        SceneDescription.load(bad)
    del d["boxes"]
    d["format"] = "rfwm-scene/1"
    bad.write_text(json.dumps(d))
    with pytest.raises(InputError, match="malformed"):
        SceneDescription.load(bad)


def test_road_projection_and_arc_length():
    road = Road(rounded_rectangle(9.0, 5.0, 1.5, spacing=0.02), 0.25)
    assert road.length == pytest.approx(2 * 6 + 2 * 2 + 2 * np.pi * 1.5, rel=1e-3)
    s = np.linspace(0, road.length, 50, endpoint=False)
    xy, heading = road.point_at(s)
    s_back, lat = road.project(xy)
    np.testing.assert_allclose(lat, 0, atol=1e-9)
    np.testing.assert_allclose(np.mod(s_back - s + 1, road.length) - 1, 0, atol=1e-6)
    left = xy + 0.3 * np.column_stack([-np.sin(heading), np.cos(heading)])
    np.testing.assert_allclose(road.project(left)[1], 0.3, atol=2e-3)


def _project_reference(road, xy):
    """NumPy reference of Road.project: every segment's clamped closest point, first argmin."""
    flat = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    d = flat[:, None, :] - road.points[None, :, :]
    l2 = road._seg_len**2
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(l2 > 0, np.clip(np.einsum("mnk,nk->mn", d, road._seg) / l2, 0.0, 1.0), 0.0)
    closest = road.points[None] + t[..., None] * road._seg[None]
    dist2 = np.sum((flat[:, None, :] - closest) ** 2, axis=2)
    j = np.argmin(dist2, axis=1)
    rows = np.arange(flat.shape[0])
    s = road.cum_length[j] + t[rows, j] * road._seg_len[j]
    rel = flat - closest[rows, j]
    cross = road._seg[j, 0] * rel[:, 1] - road._seg[j, 1] * rel[:, 0]
    return s, np.sign(cross) * np.sqrt(dist2[rows, j])


# the last: corner radius = half the width, so the straight edges collapse to repeated vertices
@pytest.mark.parametrize("shape", [(9.0, 5.0, 1.5, 0.02), (4.0, 2.5, 0.6, 0.05), (2.0, 2.0, 1.0, 0.3)])
def test_road_projection_kernel_equals_numpy_reference(shape, rng):
    length, width, radius, spacing = shape
    road = Road(rounded_rectangle(length, width, radius, spacing=spacing), 0.25)
    xy = np.concatenate(
        [
            rng.uniform(-length, length, (3000, 2)),
            road.points,  # on the vertices,
            road.points + 0.5 * road._seg,
            np.zeros((1, 2)),
        ]
    )  # mid-segments, the centre
    s, lat = road.project(xy)
    s_ref, lat_ref = _project_reference(road, xy)
    np.testing.assert_array_equal(s, s_ref)
    np.testing.assert_array_equal(lat, lat_ref)
    s1, lat1 = road.project(xy[7])  # one position: scalars
    assert s1.shape == () and s1 == s_ref[7] and lat1 == lat_ref[7]
    assert road.project(xy[:3000].reshape(10, 300, 2))[0].shape == (10, 300)
    assert np.all(np.isfinite(s)) and np.all(np.isfinite(lat))


@pytest.mark.parametrize(
    "shape, dtype",
    [
        ((3, 8, 16), np.complex64),
        ((8, 16), np.complex128),
        ((5, 3, 8, 16), np.complex64),
        ((1, 1), np.complex64),
        ((4, 0, 3), np.complex64),
    ],
)
def test_mrc_gains_kernel_equals_numpy(shape, dtype, rng):
    from rfwm.link.power import mrc_gains

    c = ((rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) * 1e-4).astype(dtype)
    got = mrc_gains(c)
    x = c.astype(np.complex128)
    np.testing.assert_array_equal(got, np.sum(x.real**2 + x.imag**2, axis=-2))
    np.testing.assert_allclose(got, np.sum(np.abs(x) ** 2, axis=-2), rtol=1e-15, atol=0)
    assert got.shape == shape[:-2] + shape[-1:] and got.dtype == np.float64
    np.testing.assert_allclose(mrc_gains(c.real.astype(np.float64)), np.sum(c.real.astype(np.float64) ** 2, axis=-2))


def test_nearest_node_kernel_equals_numpy(rng):
    from rfwm.sim_bridge.radio.atlas import _nearest_nodes

    lookup = rng.integers(0, 10_000, (37, 23)).astype(np.int32)
    origin, spacing = np.array([-2.7, -1.1]), 0.15
    xy = np.concatenate(
        [
            rng.uniform(-5, 5, (5000, 2)),  # inside and outside
            origin + spacing * (np.arange(40)[:, None] + 0.5),
            [[np.nan, 0.3]],
        ]
    )  # exact .5 ties, NaN
    ij = np.rint((xy - origin) / spacing)
    ij = np.where(np.isnan(ij), 0, ij).astype(np.int64)
    ref = lookup[np.clip(ij[:, 0], 0, 36), np.clip(ij[:, 1], 0, 22)]
    out = np.empty(len(xy), np.int32)
    _nearest_nodes(xy, origin[0], origin[1], spacing, lookup, out)
    np.testing.assert_array_equal(out, ref)


def test_single_link_rate_equals_the_batched_formula(rng):
    csi = ((rng.standard_normal((6, 8, 16)) + 1j * rng.standard_normal((6, 8, 16))) * 1e-4).astype(np.complex64)
    cfg = PowerConfig()
    batched = uplink_rate(csi, np.full(6, 0.2), cfg)
    for i in range(6):
        np.testing.assert_allclose(uplink_rate(csi[i], 0.2, cfg), batched[i], rtol=1e-13)
    assert np.ndim(uplink_rate(csi[0], 0.2, cfg)) == 0


def test_precomputed_gains_give_the_same_power_rates_and_site_gains(rng):
    """The closed loop's per-step path computes the MRC gains once and passes them on."""
    cfg = PowerConfig()
    for scale in (1e-5, 1e-4, 1e-3):
        csi = ((rng.standard_normal((3, 8, 16)) + 1j * rng.standard_normal((3, 8, 16))) * scale).astype(np.complex64)
        g = mrc_gains(csi)
        np.testing.assert_array_equal(site_gains_db_from_gains(g), site_gains_db(csi))
        for s in range(3):
            p = required_power(csi[s], cfg)
            assert required_power_from_gains(g[s], cfg) == p
            assert uplink_rate(csi[s], float(p), cfg, gains=g[s]) == uplink_rate(csi[s], float(p), cfg)
            assert uplink(csi[s], 4096, cfg, power_w=float(p), gains=g[s]) == uplink(csi[s], 4096, cfg)
            assert downlink_latency_s(csi[s], cfg, gains=g[s]) == downlink_latency_s(csi[s], cfg)
    with pytest.raises(InputError, match="MRC gains"):
        required_power_from_gains(np.array([1e-9, np.nan]), cfg)
    with pytest.raises(InputError, match="MRC gains"):
        required_power_from_gains(np.zeros(0), cfg)


def test_power_bisection_stops_early_without_changing_the_result(rng):
    """_solve_power stops once lo and hi are adjacent floats; every further step of the full
    bisection would keep hi, so the result is the same bits as all iterations."""
    from rfwm.link.power import _solve_power

    def full(beta, need, iterations):
        out = []
        for row in beta:
            bmax = row.max()
            if bmax <= 0:
                out.append(np.inf)
                continue
            lo = np.log(np.expm1(need / len(row) * np.log(2.0))) - np.log(bmax) - 1e-9
            hi = need * np.log(2.0) - np.log(bmax) + 1.0
            for _ in range(iterations):
                mid = 0.5 * (lo + hi)
                if np.sum(np.log1p(np.exp(mid) * row)) / np.log(2.0) >= need:
                    hi = mid
                else:
                    lo = mid
            out.append(np.exp(hi))
        return np.array(out)

    beta = 10 ** rng.uniform(-2, 6, (200, 16))
    beta[0] = 0.0
    for need in (0.5, 4.9, 40.0):
        np.testing.assert_allclose(_solve_power(beta, need, 100), full(beta, need, 100), rtol=1e-12)
        assert np.array_equal(_solve_power(beta, need, 100), _solve_power(beta, need, 300))


def test_box_mesh_is_closed_and_outward():
    b = Box("b", (1.0, 2.0, 0.5), (2.0, 1.0, 1.0), "wood", yaw=0.4)
    v, f = box_mesh(b)
    tri = v[f].astype(np.float64)
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = np.einsum("ij,ij->i", normals, tri.mean(axis=1) - np.asarray(b.center))
    assert np.all(outward > 0)
    # signed volume of a closed outward mesh equals the box volume
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert vol == pytest.approx(2.0, rel=1e-5)


def test_mitsuba_export_writes_every_object(tmp_path):
    sc = get_scenario("E2").scene
    xml = export_mitsuba(sc, tmp_path)
    root = ET.parse(xml).getroot()
    shapes = root.findall("shape")
    assert len(shapes) == len(sc.boxes) + 1
    for s in shapes:
        fn = s.find("string").get("value")
        data = (tmp_path / fn).read_bytes()
        assert data.startswith(b"ply\nformat binary_little_endian")
    assert {b.get("id") for b in root.findall("bsdf")} >= {"mat-metal", "mat-brick", "mat-medium_dry_ground"}


def test_libllvm_is_found_and_exported(monkeypatch):
    path = drjit_setup.find_libllvm()
    assert path is not None and drjit_setup._major(path) >= 17
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    assert drjit_setup.ensure_drjit_llvm() == path
    assert os.environ["DRJIT_LIBLLVM_PATH"] == path


def test_missing_llvm_names_the_package(monkeypatch):
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(drjit_setup, "find_libllvm", lambda: None)
    monkeypatch.setattr(drjit_setup, "has_cuda_gpu", lambda: False)
    with pytest.raises(drjit_setup.MissingLLVMError, match="libllvm19"):
        drjit_setup.ensure_drjit_llvm()


def test_llvm_version_parsing():
    assert drjit_setup._major("/usr/lib/x86_64-linux-gnu/libLLVM-19.so") == 19
    assert drjit_setup._major("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert drjit_setup._major("/usr/lib/llvm-17/lib/libLLVM.so") == 17
    assert drjit_setup._major("/usr/lib/x86_64-linux-gnu/libLLVM-14.so.1") == 14


# ---------------------------------------------------------------- target power


def test_flat_channel_power_has_the_closed_form():
    cfg = PowerConfig(p_min_w=0.0, p_max_w=np.inf)
    m, k = 8, 16
    for gain in (1e-8, 1e-6, 3e-5):
        csi = np.full((m, k), np.sqrt(gain / m), dtype=np.complex128)  # ||g_k||^2 = gain
        beta = gain / (cfg.noise_power_w * 10 ** (cfg.link_margin_db / 10))
        expect = (2 ** (cfg.target_rate_bps / cfg.bandwidth_hz) - 1) / beta
        assert required_power(csi, cfg) == pytest.approx(expect, rel=1e-9)


def test_power_meets_the_target_rate_on_random_channels(rng):
    cfg = PowerConfig(p_min_w=0.0, p_max_w=np.inf)
    csi = (rng.normal(size=(50, 8, 16)) + 1j * rng.normal(size=(50, 8, 16))) * 10 ** rng.uniform(-4, -2, (50, 1, 1))
    p = required_power(csi, cfg)
    np.testing.assert_allclose(uplink_rate(csi, p, cfg), cfg.target_rate_bps, rtol=1e-9)
    # stronger channel -> less power, exactly inversely in the flat case, monotone in general
    assert np.all(required_power(csi * 2, cfg) < p)


def test_power_is_clipped_and_dead_channels_get_p_max():
    cfg = PowerConfig()
    assert required_power(np.ones((8, 16)), cfg) == cfg.p_min_w  # absurdly strong
    assert required_power(np.zeros((8, 16)), cfg) == cfg.p_max_w  # no energy at all
    assert required_power(np.full((8, 16), 1e-9), cfg) == cfg.p_max_w  # far too weak
    with pytest.raises(InputError):
        required_power(np.full((8, 16), np.nan), cfg)
    with pytest.raises(InputError):
        required_power(np.ones(16), cfg)


def test_serving_selection_policies():
    g = np.array([[-40, -50, -60], [-45, -43, -60], [-50, -44, -60], [-50, -48, -45], [-50, -48, -40.0]])
    np.testing.assert_array_equal(select_serving(g, "fixed", 2), [2] * 5)
    np.testing.assert_array_equal(select_serving(g, "strongest", hysteresis_db=3, ttt_steps=1), [0, 0, 1, 1, 2])
    # A3 time-to-trigger of 2 steps: site 1 leads for one step only, then site 2 for two
    np.testing.assert_array_equal(select_serving(g, "strongest", hysteresis_db=3, ttt_steps=2), [0, 0, 0, 0, 2])
    with pytest.raises(InputError, match="unknown serving policy"):
        select_serving(g, "best")
    with pytest.raises(InputError):
        select_serving(g, "fixed", 5)


def test_target_power_picks_the_serving_site(rng):
    csi = (rng.normal(size=(6, 3, 8, 16)) + 1j * rng.normal(size=(6, 3, 8, 16))) * 1e-3
    serving = np.array([0, 1, 2, 2, 1, 0])
    p = target_power(csi, serving)
    for t in range(6):
        assert p[t] == required_power(csi[t, serving[t]])
    assert site_gains_db(csi).shape == (6, 3)


def test_scenarios_presets_and_errors():
    assert get_scenario("e1").radio.carrier_hz == 2.14e9
    assert get_scenario("E4").radio.carrier_hz == 1.9e9
    assert get_scenario("E4", 2.6e9).radio.carrier_hz == 2.6e9
    assert get_scenario("E3").serving_policy == "strongest"
    assert get_scenario("E4").radio.ap_spacing_m == get_scenario("E1").radio.ap_spacing_m
    with pytest.raises(InputError, match="E1, E2, E3, E4"):
        get_scenario("E9")
    with pytest.raises(InputError, match="1.9 GHz, 2.6 GHz"):
        get_scenario("E4", 3.5e9)
