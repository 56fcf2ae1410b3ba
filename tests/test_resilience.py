"""Adaptive resilience (E7/E8): the Delta_t formula and the detector's statistic, HSV
transforms against colorsys, the selection recovering a known transformation, VAE
adaptation lowering the reconstruction error, occlusion estimation, the perturbations in
the rendered world, and closed-loop runs where the detector fires on a perturbed run and
stays quiet on a nominal one."""

import colorsys
import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from rfwm.cli.main import main
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.errors import InputError
from rfwm.infra.model_registry import shipped_model
from rfwm.observation import TransformParams, render_mask, road_mask
from rfwm.resilience.hsv import IDENTITY, HSVTransform, apply_hsv, default_theta_set, hsv_to_rgb, rgb_to_hsv
from rfwm.resilience.inconsistency import (
    DetectorConfig,
    InconsistencyDetector,
    cusum,
    imagined_latents,
    latent_inconsistency,
)
from rfwm.resilience.vae import (
    MaskVAE,
    adaptation_set,
    estimate_occlusion,
    fit_vae,
    pack_masks,
    reconstruction_error,
    unpack_masks,
)
from rfwm.sim_bridge.robot.perturbations import DUSK_LIGHT, MudPatches, VisualPerturbation


def test_latent_inconsistency_by_hand():
    z_hat = np.array([[1.0, 0, 0, 1], [0, 1, 0, 1]])
    z = np.array([[0.0, 1, 0, 1], [0, 1, 0, 1]])
    alpha = np.array([0.7, 0.3])
    assert latent_inconsistency(z_hat, z, alpha) == pytest.approx(0.7 * np.sqrt(2))
    assert latent_inconsistency(z, z, alpha) == 0.0
    with pytest.raises(ValueError):
        latent_inconsistency(z_hat, z, np.ones(3))


def test_cusum_by_hand():
    d = np.array([np.nan, 1.0, 3.0, 3.0, 0.0, np.nan, 5.0])
    # mu0 + kappa = 1.5: increments -0.5, 1.5, 1.5, -1.5, (skip), 3.5
    assert cusum(d, 1.0, 0.5).tolist() == [0.0, 0.0, 1.5, 3.0, 1.5, 1.5, 5.0]
    assert cusum(d, 1.0, 0.5, warmup=3).tolist() == [0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 3.5]


def test_hsv_matches_colorsys_and_round_trips(rng):
    x = rng.integers(0, 256, size=(500, 3)).astype(np.uint8)
    ref = np.array([colorsys.rgb_to_hsv(*(c / 255.0)) for c in x.astype(np.float64)])
    ref[:, 0] *= 360
    hsv = rgb_to_hsv(x)
    dh = np.abs(hsv[:, 0] - ref[:, 0])
    assert np.all(np.minimum(dh, 360 - dh) < 1e-3) and np.allclose(hsv[:, 1:], ref[:, 1:], atol=1e-6)
    assert np.array_equal(hsv_to_rgb(hsv), x)
    img = x.reshape(10, 50, 3)
    assert apply_hsv(img, IDENTITY) is img
    out = apply_hsv(img, HSVTransform(0.0, 0.5, 2.0))
    o, i = rgb_to_hsv(out), rgb_to_hsv(img)
    assert np.allclose(o[..., 2], np.minimum(1, 2 * i[..., 2]), atol=3 / 255)
    theta = default_theta_set()
    assert theta[0].is_identity and len(set(theta)) == len(theta)
    with pytest.raises(InputError):
        apply_hsv(img.astype(np.float32), IDENTITY)
    with pytest.raises(InputError):
        HSVTransform(0, -1, 1)


def band_masks(n: int, rng, size: int = 64) -> np.ndarray:
    """Synthetic road masks: a band of random width, offset and slope."""
    yy, xx = np.mgrid[0:size, 0:size]
    out = np.zeros((n, size, size), bool)
    for i in range(n):
        c, w, slope = rng.uniform(22, 42), rng.uniform(12, 24), rng.uniform(-0.4, 0.4)
        out[i] = np.abs(xx - (c + slope * (yy - size / 2))) <= w / 2
    return out


def test_mask_packing_and_occlusion_estimate(rng):
    m = band_masks(20, rng)
    assert np.array_equal(unpack_masks(pack_masks(m)), m)
    straight = np.zeros((20, 64, 64), bool)  # a road band that jitters by a few pixels
    for i, c in enumerate(rng.integers(28, 36, size=20)):
        straight[i, :, c - 12 : c + 12] = True
    freq = straight.mean(axis=0)
    occ_true = np.zeros((64, 64), bool)
    occ_true[20:30, 28:36] = True  # in the middle of every band
    occ_true[0:8, 0:8] = True  # over nominal grass: nothing to estimate
    recent = straight[:6] & ~occ_true
    assert np.array_equal(estimate_occlusion(recent, freq, dilate=0), occ_true & (freq >= 0.5))
    assert estimate_occlusion(recent, freq, dilate=1).sum() > occ_true[20:30, 28:36].sum()
    assert not estimate_occlusion(straight[:6], freq).any()  # nothing hidden, nothing estimated
    with pytest.raises(InputError):
        estimate_occlusion(recent[:, :10], freq)
    inputs, targets = adaptation_set(m, occ_true, 0.5, np.random.default_rng(0))
    assert len(inputs) == 10 and not (inputs & occ_true).any() and np.array_equal(inputs, targets & ~occ_true)
    with pytest.raises(InputError):
        adaptation_set(m, occ_true, 0.0, rng)


def test_lens_check_by_hand(rng):
    from rfwm.resilience.lens import core_pixels, pack_core, persistent_occlusion, unpack_core

    freq = np.zeros((8, 8))
    freq[:, 2:6] = 0.95
    freq[:, 6] = 0.5
    core = core_pixels(freq, 0.9)
    assert core.sum() == 32 and not core[:, 6].any()
    masks = np.zeros((3, 8, 8), bool)
    masks[:, :, 2:6] = True
    assert persistent_occlusion(masks, core) == 0.0
    masks[:, 0:2, 2:4] = False  # 4 core pixels hidden in every frame
    masks[1, 4, 4] = False  # one hidden in a single frame only: not persistent
    assert persistent_occlusion(masks, core) == pytest.approx(4 / 32)
    assert persistent_occlusion(masks, np.zeros((8, 8), bool)) == 0.0
    big = rng.random((64, 64)) > 0.5
    np.testing.assert_array_equal(unpack_core(pack_core(big)), big)
    with pytest.raises(InputError, match="core map"):
        persistent_occlusion(masks[:, :4], core)
    with pytest.raises(InputError, match="packed core"):
        unpack_core("8x8:zz")
    with pytest.raises(InputError, match="level"):
        core_pixels(freq, 0.0)


def test_vae_adaptation_lowers_reconstruction_error(rng):
    torch.manual_seed(0)
    past = band_masks(256, rng)
    vae = MaskVAE()
    fit_vae(vae, past, past, epochs=6, seed=0)
    occ = np.zeros((64, 64), bool)
    occ[10:40, 24:40] = True
    test = band_masks(64, np.random.default_rng(99))
    degraded = test & ~occ
    before = reconstruction_error(vae, degraded, test)
    inputs, targets = adaptation_set(past, occ, 1.0, np.random.default_rng(1))
    hist = fit_vae(vae, inputs, targets, epochs=6, seed=1)
    after = reconstruction_error(vae, degraded, test)
    assert hist[-1]["loss"] < hist[0]["loss"]
    assert after < 0.6 * before, (before, after)


def test_detector_formula_matches_manual_imagination():
    from rfwm.cjepa.networks import CJEPA, CJEPAConfig

    torch.manual_seed(0)
    model = CJEPA(CJEPAConfig(deter=32, groups=4, classes=4, embed=16, hidden=32, depth=4)).eval()
    cfg = DetectorConfig(window=3, threshold=1.0, mu0=0.2, kappa=0.1, warmup=0)
    det = InconsistencyDetector(model, cfg)
    h, z = model.rssm.initial(1)
    states = []
    for t in range(6):
        a = torch.nn.functional.one_hot(torch.tensor([t % 5]), 5).float()
        h = model.rssm.step_deter(h, z, a)
        z = torch.nn.functional.one_hot(torch.randint(0, 4, (1, 4)), 4).float().flatten(-2)
        d = det.push(h, z, None, a, observed=(t != 4))
        states.append((h, z, a, t != 4))
        if t < 3:
            assert np.isnan(d)
    # by hand for the last step: anchor = state 2, actions a_2..a_4, observed z_3, z_5 (z_4 skipped)
    z_hat = imagined_latents(model, states[2][0], states[2][1], torch.stack([s[2] for s in states[2:5]]))[:, 0]
    obs = [(k, states[3 + k][1][0]) for k in range(3) if states[3 + k][3]]
    alpha = np.full(3, 1 / 3)
    idx = [k for k, _ in obs]
    a = alpha[idx] * (alpha.sum() / alpha[idx].sum())
    ref = latent_inconsistency(z_hat[idx].numpy(), torch.stack([v for _, v in obs]).numpy(), a)
    assert d == pytest.approx(ref)


def test_perturbations_change_the_camera(cache):
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv

    grid = GridConfig(spacing=0.4)
    env = RoadLoopEnv("E1", grid=grid, perturbation=VisualPerturbation("illumination", start=2))
    obs0, info0 = env.reset(seed=0)
    nominal = RoadLoopEnv("E1", grid=grid)
    _, ref = nominal.reset(seed=0)
    assert np.array_equal(info0["camera"], ref["camera"])  # before the onset: nominal light
    for _ in range(2):
        obs, r, *_rest, info = env.step(0)
        _, _, *_r2, ref = nominal.step(0)
    dusk = info["camera"]
    assert dusk.mean() < 0.7 * ref["camera"].mean()  # darker ...
    assert road_mask(ref["camera"]).mean() > 0.5 and road_mask(dusk).mean() < 0.05  # ... and the road is lost
    fixed = road_mask(apply_hsv(dusk, HSVTransform(0, 0.5, 2.0)))
    assert (fixed == road_mask(ref["camera"])).mean() > 0.95  # an HSV theta in Theta restores it
    mud = MudPatches()
    m = mud.mask(64, 64)
    assert 0.4 < m.mean() < 0.8 and np.array_equal(m, mud.mask(64, 64))
    muddy = mud.apply(ref["camera"])
    assert np.array_equal(muddy[~m], ref["camera"][~m]) and not road_mask(muddy)[m].any()
    env.close()
    nominal.close()
    with pytest.raises(InputError):
        VisualPerturbation("fog")
    assert DUSK_LIGHT.render_kwargs()["lightColor"] == [1.0, 0.7, 0.4]


def test_auto_mode_tells_global_from_local_changes():
    """Auto mode: the whole core hidden -> HSV (illumination), part of it -> VAE
    (obstruction), the lens quiet -> HSV only if theta* restored consistency."""
    from rfwm.cjepa.agent import CJEPAAgent
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.resilience.lens import core_pixels, pack_core
    from rfwm.resilience.mechanism import AdaptiveResilience, ResilienceConfig
    from rfwm.resilience.vae import load_vae

    vae, past, _ = load_vae(shipped_model("vae_e1"))
    core = core_pixels(past.mean(axis=0))
    det = DetectorConfig(window=5, lens_core=pack_core(core), lens_threshold=0.1)
    res = AdaptiveResilience(
        CJEPAAgent(model_from_checkpoint(shipped_model("cjepa_e1"))[0]),
        TransformParams(),
        det,
        ResilienceConfig(mode="auto"),
        vae,
        past,
    )
    cases = {"global": np.zeros((64, 64), bool), "local": core & (np.arange(64)[None, :] > 32), "none": core}
    for name, mask in cases.items():
        res.recent_masks.clear()
        res.recent_masks.extend([mask] * 5)
        res.last_occlusion = res.lens_check()  # what after_step records before deciding
        for restored in (False, True):
            ev = {}
            picks_hsv = res._auto_picks_hsv(restored, ev)
            assert picks_hsv == {"global": True, "local": False, "none": restored}[name]
            assert ev.get("change") == (None if name == "none" else name)


def test_selection_recovers_a_known_transformation(cache):
    """Frames of a nominal drive, darkened and tinted by the inverse of a theta in Theta:
    eq. transformation_selection picks a theta whose masks are the nominal ones."""
    from rfwm.cjepa.agent import CJEPAAgent
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.resilience.mechanism import AdaptiveResilience, ResilienceConfig
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv

    model = model_from_checkpoint(shipped_model("cjepa_e1"))[0]
    env = RoadLoopEnv("E1", grid=GridConfig(spacing=0.4), action_mode="discrete")
    agent = CJEPAAgent(model)
    theta = TransformParams()
    res = AdaptiveResilience(agent, theta, DetectorConfig(window=5), ResilienceConfig(adapt=True, mode="hsv"))
    obs, info = env.reset(seed=1)
    cams, acts, states = [], [], []
    for t in range(60):
        agent.observe(obs)
        states.append((agent.h.clone(), agent.z.clone()))
        a = agent.act()
        acts.append(agent.prev_action.clone())
        cams.append(info["camera"])
        obs, _, term, trunc, info = env.step(a)
        assert not term
    env.close()
    truth = HSVTransform(0.0, 0.5, 2.0)
    assert truth in res.theta_set
    inverse = HSVTransform(0.0, 1 / truth.sat_scale, 1 / truth.val_scale)
    anchor = 50
    frames = apply_hsv(np.stack(cams[anchor + 1 : anchor + 6]), inverse)
    assert road_mask(frames).mean() < 0.5 * road_mask(np.stack(cams[anchor + 1 : anchor + 6])).mean()
    h0, z0 = states[anchor]
    scores, _ = res.score_pipelines(
        h0, z0, torch.stack(acts[anchor : anchor + 5]), frames, [(t, False) for t in res.theta_set]
    )
    best = res.theta_set[int(np.argmin(scores))]
    nominal = road_mask(np.stack(cams[anchor + 1 : anchor + 6]))
    assert (road_mask(apply_hsv(frames, best)) == nominal).mean() > 0.97, best
    assert scores.min() < scores[0]  # better than doing nothing


def _run(tmp_path, name, *args):
    out = tmp_path / name
    res = CliRunner().invoke(main, ["closed-loop", "--spacing", "0.4", "-o", str(out), *args])
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    trace = np.genfromtxt(out / "trace.csv", delimiter=",", names=True, dtype=None, encoding=None)
    return m, trace, res.output


@pytest.mark.slow
def test_detector_fires_on_e7_and_stays_quiet_on_e1(cache, tmp_path):
    m, trace, _ = _run(
        tmp_path, "e1", "--scenario", "E1", "--controller", "always", "--max-steps", "160", "--seed", "4"
    )
    assert "resilience" not in m
    # the same nominal run with the detector logging (the shipped calibration): quiet
    from rfwm.experiments.closed_loop import ClosedLoopSpec, run_closed_loop

    spec = ClosedLoopSpec(scenario="E7", controller="always", max_steps=160, seed=4, onset=10_000, spacing=0.4)
    quiet = run_closed_loop(spec, tmp_path / "e7_late")
    assert quiet["resilience"]["detections"] == 0
    tq = np.genfromtxt(tmp_path / "e7_late" / "trace.csv", delimiter=",", names=True)
    assert np.isfinite(tq["delta"][45:]).all() and np.array_equal(tq["x"], trace["x"])
    m7, t7, out = _run(
        tmp_path,
        "e7",
        "--scenario",
        "E7",
        "--controller",
        "always",
        "--max-steps",
        "160",
        "--seed",
        "4",
        "--onset",
        "60",
        "--no-adapt",
    )
    r = m7["resilience"]
    assert r["detections"] >= 1 and r["adaptations"] == 0 and 60 <= r["first_detection_step"] <= 100
    assert t7["detected"].sum() == r["detections"] and m7["adapt"] is False
    a7, ta, out = _run(
        tmp_path,
        "e7a",
        "--scenario",
        "E7",
        "--controller",
        "always",
        "--max-steps",
        "160",
        "--seed",
        "4",
        "--onset",
        "60",
        "--mode",
        "hsv",
    )
    ev = a7["resilience"]["first_adaptation"]
    assert ev["action"] == "hsv" and ev["theta"]["val_scale"] > 1 and "adaptation(s)" in out
    assert (tmp_path / "e7a" / "resilience.png").stat().st_size > 1000
    assert a7["uplink_energy_J"] > 0


@pytest.mark.slow
def test_e8_vae_adaptation_in_the_loop(cache, tmp_path):
    m, trace, out = _run(
        tmp_path,
        "e8",
        "--scenario",
        "E8",
        "--max-steps",
        "400",
        "--seed",
        "4",
        "--onset",
        "60",
        "--mode",
        "vae",
        "--ratio",
        "0.05",
        "--epochs",
        "1",
    )
    r = m["resilience"]
    # the lens check sees the mud within K = 5 frames, long before Delta_t would
    assert r["detections"] >= 1 and 60 < r["first_detection_step"] <= 66 and r["events"][0]["trigger"] == "lens"
    assert r["events"][0]["occlusion"] > 0.3 and np.nanmax(trace["occlusion"][:60]) < 0.1
    ev = r["first_adaptation"]
    assert ev is not None and ev["action"] == "vae" and ev["samples"] == round(0.05 * 4000)
    assert ev["hold_steps"] == int(np.ceil(ev["adaptation_modelled_s"] / CONTROL_STEP_S - 1e-9)) >= 1
    assert trace["adapting"].sum() >= ev["hold_steps"] - 1
    assert r["vae_active"] and 0 < ev["occluded_fraction"] < 1
    assert m["termination"] != "stationary"


def test_resilience_cli_errors(tmp_path):
    r = CliRunner()
    res = r.invoke(main, ["closed-loop", "--scenario", "E8", "--ratio", "0", "-o", str(tmp_path / "x")])
    assert res.exit_code == 2 and "ratio" in res.output
    res = r.invoke(main, ["closed-loop", "--scenario", "E9", "-o", str(tmp_path / "x")])
    assert res.exit_code == 2 and "E9" in res.output
    res = r.invoke(
        main, ["closed-loop", "--scenario", "E7", "--detector", str(tmp_path / "nope.json"), "-o", str(tmp_path / "x")]
    )
    assert res.exit_code == 2 and "calibration" in res.output
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    res = r.invoke(main, ["closed-loop", "--scenario", "E7", "--detector", str(bad), "-o", str(tmp_path / "x")])
    assert res.exit_code == 2 and "not a detector calibration" in res.output
    res = r.invoke(
        main, ["closed-loop", "--scenario", "E8", "--vae", str(tmp_path / "none.pt"), "-o", str(tmp_path / "x")]
    )
    assert res.exit_code == 2 and "no such checkpoint" in res.output
    res = r.invoke(main, ["train-vae", "--data", str(tmp_path), "-o", str(tmp_path / "v.pt")])
    assert res.exit_code == 2 and "no episode_" in res.output
    res = r.invoke(main, ["sweep-resilience", "-o", str(tmp_path / "s"), "--scenarios", "E1"])
    assert res.exit_code == 2 and "E7 and/or E8" in res.output
    res = r.invoke(main, ["calibrate-detector", "--margin", "0.5", "-o", str(tmp_path / "d.json")])
    assert res.exit_code == 2


def test_calibrate_detector_defaults():
    """The default output is a file in the working directory (not the installed models), and
    the window K is the detector's own default."""
    from pathlib import Path

    from rfwm.cli.resilience import calibrate_detector_cmd
    from rfwm.experiments.resilience import CalibrateDetectorSpec

    output = next(p for p in calibrate_detector_cmd.params if p.name == "output")
    assert output.default == Path("detector_e1.json") and not output.default.is_absolute()
    assert CalibrateDetectorSpec.field_default("window") == DetectorConfig.window
    res = CliRunner().invoke(main, ["calibrate-detector", "--help"])
    assert res.exit_code == 0 and str(shipped_model("vae_e1").parent) not in res.output


@pytest.mark.slow
def test_calibrate_detector_takes_the_core_map_from_the_given_vae(cache, tmp_path):
    from rfwm.resilience.lens import core_pixels, pack_core
    from rfwm.resilience.vae import load_vae

    out = tmp_path / "d.json"
    args = ["calibrate-detector", "--seeds", "3", "--max-steps", "60", "--spacing", "0.4", "-o", str(out)]
    res = CliRunner().invoke(main, args + ["--vae", str(tmp_path / "none.pt")])
    assert res.exit_code == 2 and "none.pt" in res.output and not out.exists()
    res = CliRunner().invoke(main, args + ["--vae", str(shipped_model("vae_e1"))])
    assert res.exit_code == 0, res.output
    d = json.loads(out.read_text())
    past = load_vae(shipped_model("vae_e1"))[1]
    assert d["detector"]["lens_core"] == pack_core(core_pixels(past.mean(axis=0)))
    assert d["detector"]["threshold"] > 0 and d["runs"][0]["steps"] == 60


def test_shipped_vae_and_detector_load():
    from rfwm.resilience.vae import load_vae

    vae, past, meta = load_vae(shipped_model("vae_e1"))
    assert past.shape == (meta["frames"], 64, 64) and past.dtype == bool
    assert reconstruction_error(vae, past[:200], past[:200]) < 0.05
    d = json.loads((shipped_model("detector_e1")).read_text())
    cfg = DetectorConfig(**{k: tuple(v) if k == "alpha" and v is not None else v for k, v in d["detector"].items()})
    assert cfg.threshold > 0 and cfg.mu0 > 0 and cfg.weights().shape == (cfg.window,)
    for run in d["runs"]:
        assert run["cusum_max"] * d["margin"] <= cfg.threshold + 1e-9
    from rfwm.resilience.lens import unpack_core

    core = unpack_core(cfg.lens_core)
    assert core.shape == (64, 64) and 0.2 < core.mean() < 0.9
    assert d["lens_check"]["nominal_max"] * d["lens_check"]["margin"] <= cfg.lens_threshold + 1e-12 < 0.5


def test_train_vae_cli_on_tiny_episodes(tmp_path, rng):
    from rfwm.infra.io import save_npz

    data = tmp_path / "eps"
    data.mkdir()
    for i in range(2):
        masks = band_masks(12, rng)
        save_npz(
            data / f"episode_{i:04d}.npz",
            obs=render_mask(masks),
            action=np.zeros(11, np.int64),
            reward=np.zeros(11, np.float32),
            terminated=np.zeros(11, bool),
        )
    out = tmp_path / "vae.pt"
    res = CliRunner().invoke(
        main, ["train-vae", "--data", str(data), "-o", str(out), "--frames", "20", "--epochs", "2", "--seed", "3"]
    )
    assert res.exit_code == 0, res.output
    from rfwm.resilience.vae import load_vae

    vae, past, meta = load_vae(out)
    assert past.shape == (20, 64, 64) and meta["epochs"] == 2 and meta["seed"] == 3
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["command"] == "train-vae" and (tmp_path / "vae_curves.png").stat().st_size > 1000


@pytest.mark.slow
def test_sweep_resilience_runs_and_reruns_skip(cache, tmp_path):
    out = tmp_path / "sw"
    args = [
        "sweep-resilience",
        "-o",
        str(out),
        "--scenarios",
        "E7",
        "--seeds",
        "4",
        "--max-steps",
        "100",
        "--onset",
        "45",
        "--spacing",
        "0.4",
    ]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    rows = json.loads((out / "resilience.json").read_text())["rows"]
    assert [(r["scenario"], r["adapt"]) for r in rows] == [("E7", False), ("E7", True)]
    assert all(r["detections"] >= 1 for r in rows) and rows[1]["adaptations"] >= 1
    assert (out / "e7_reward.png").stat().st_size > 1000 and (out / "resilience.csv").exists()
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("e7/*/metrics.json")}
    assert len(stamps) == 2
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0 and {p: p.stat().st_mtime_ns for p in stamps} == stamps  # finished: skipped
