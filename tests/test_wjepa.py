"""W-JEPA: representations (batch == online, against the reference kernels), networks, EMA,
losses, baselines, training with checkpoints/resume, the CLI and evaluation on a tiny split."""

import json
from pathlib import Path

import numpy as np
import persim
import pytest
import ripser
import torch
from click.testing import CliRunner

import rfwm
from rfwm.cli.main import main
from rfwm.infra.errors import InputError
from rfwm.infra.io import save_npz
from rfwm.link.power import target_power
from rfwm.synthetic import example_csi
from rfwm.wjepa.baselines import fit_linear_ar, horizon_errors, predict_last_value, predict_linear_ar, select_ar
from rfwm.wjepa.dataset import EpisodeData, WindowSampler, cached_features, load_episode
from rfwm.wjepa.features import (
    OnlineRepresentation,
    ReprConfig,
    episode_features,
    feature_shapes,
    fit_pi_grid,
    raw_csi_features,
    site_gain_db,
)
from rfwm.wjepa.model_io import build_model, load_wjepa, predict_step
from rfwm.wjepa.networks import WJEPA, WJEPAConfig
from rfwm.wjepa.run import train
from rfwm.wjepa.trainer import TrainConfig, Trainer, batch_loss, predict_episode

H = 3


@pytest.fixture(scope="module")
def csi():
    x, _ = example_csi(n_steps=160, seed=3)
    return x


def small_cfgs(csi):
    return {
        "csi": ReprConfig(kind="csi"),
        "spectrogram": ReprConfig(kind="spectrogram", window_length=24, segment_length=8, hop=4),
        "pi": fit_pi_grid([csi], ReprConfig(kind="pi", window_length=20, dim=3, pixels=6)),
    }


def synthetic_episode_files(root: Path, n: int = 3, steps: int = 120, seed: int = 0) -> tuple[Path, Path]:
    """Episodes with the real CSI model and target power, and random imagined latents."""
    data, lat = root / "data", root / "latents"
    data.mkdir(parents=True, exist_ok=True)
    lat.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(n):
        g, _ = example_csi(n_steps=steps, seed=seed + i)
        p = target_power(g, np.zeros(steps, np.int64))
        save_npz(data / f"episode_{i:04d}.npz", csi=g, target_power=p)
        save_npz(
            lat / f"episode_{i:04d}.npz",
            h_imag=rng.standard_normal((steps, 5, 200)).astype(np.float16),
            z_imag=rng.integers(0, 32, (steps, 5, 32)).astype(np.uint8),
        )
    return data, lat


# ---------------------------------------------------------------- representations


@pytest.mark.parametrize("kind", ["csi", "spectrogram", "pi"])
def test_online_equals_batch(csi, kind):
    cfg = small_cfgs(csi)[kind]
    batch = episode_features(csi, cfg)
    shape, side = feature_shapes(cfg, csi.shape[1:])
    assert batch["x"].shape[0] == csi.shape[0]
    assert int(np.prod(batch["x"].shape[1:])) == int(np.prod(shape))
    if side:
        assert batch["side"].shape == (csi.shape[0],) + side
    assert all(np.all(np.isfinite(v)) for v in batch.values())
    rep = OnlineRepresentation(cfg, csi.shape[1:])
    rows = [rep.push(g) for g in csi]
    for key, arr in batch.items():
        np.testing.assert_allclose(np.stack([r[key] for r in rows]), arr, rtol=1e-5, atol=1e-4)


def test_spectrogram_window_matches_direct_call(csi):
    cfg = small_cfgs(csi)["spectrogram"]
    feats = episode_features(csi, cfg)["x"]
    t = 60
    win = csi[t - cfg.window_length + 1 : t + 1]  # (tau, S, M, K)
    series = np.moveaxis(win.reshape(win.shape[0], 3, -1), 0, -1)
    ref = rfwm.spectrogram(series, cfg.segment_length, cfg.hop).mean(axis=1)
    ref_db = 10 * np.log10(np.maximum(np.fft.fftshift(ref, axes=-2), 1e-13))
    np.testing.assert_allclose(feats[t], ref_db, rtol=1e-4, atol=1e-3)


def test_persistence_image_matches_ripser_persim(csi):
    cfg = small_cfgs(csi)["pi"]
    feats = episode_features(csi, cfg)
    t, site = 90, 1
    series = site_gain_db(csi)[t - cfg.window_length + 1 : t + 1, site]
    cloud = rfwm.delay_embedding(series, cfg.dim, cfg.delay)
    dgms = ripser.ripser(cloud, maxdim=1)["dgms"]
    imager = persim.PersistenceImager(
        birth_range=cfg.birth_range,
        pers_range=cfg.pers_range,
        pixel_size=cfg.pixel_size,
        kernel_params={"sigma": cfg.pixel_size**2},
    )
    for hdim in (0, 1):
        d = dgms[hdim][np.isfinite(dgms[hdim][:, 1])]
        ref = imager.transform(d) if len(d) else np.zeros((cfg.pixels, cfg.pixels))
        np.testing.assert_allclose(feats["x"][t, site, hdim], ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(feats["side"][t], site_gain_db(csi[t : t + 1])[0], rtol=1e-6)


def test_raw_csi_features_unit_norm_and_level(csi):
    f = raw_csi_features(csi[:5])
    S, MK = 3, 8 * 16
    re, im = f[:, : S * MK].reshape(5, S, MK), f[:, S * MK : 2 * S * MK].reshape(5, S, MK)
    np.testing.assert_allclose((re**2 + im**2).sum(-1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(f[:, -S:], site_gain_db(csi[:5]), rtol=1e-5)


def test_repr_config_validation_and_bad_csi():
    with pytest.raises(InputError, match="representation must be one of"):
        ReprConfig(kind="wavelet").validate()
    with pytest.raises(InputError, match="exceeds the window length"):
        ReprConfig(kind="spectrogram", window_length=8, segment_length=16).validate()
    with pytest.raises(InputError, match="too short"):
        ReprConfig(kind="pi", window_length=4, dim=5).validate()
    with pytest.raises(InputError, match="complex CSI"):
        episode_features(np.ones((10, 3, 8, 16)), ReprConfig(kind="csi"))
    bad = np.ones((10, 3, 8, 16), np.complex64)
    bad[3, 0, 0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        episode_features(bad, ReprConfig(kind="csi"))
    rep = OnlineRepresentation(ReprConfig(kind="csi"), (3, 8, 16))
    with pytest.raises(InputError, match="shape"):
        rep.push(np.ones((3, 8), np.complex64))


def test_feature_cache_rebuilds_corrupt_entry(csi, tmp_path, monkeypatch):
    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path))
    cfg = small_cfgs(csi)["spectrogram"]
    a = cached_features(csi, cfg)
    files = list((tmp_path / "repr").glob("*.npz"))
    assert len(files) == 1
    files[0].write_bytes(b"PK\x03\x04 truncated")
    b = cached_features(csi, cfg)
    np.testing.assert_array_equal(a["x"], b["x"])
    other = cached_features(csi, ReprConfig(kind="spectrogram", window_length=24, segment_length=8, hop=2))
    assert other["x"].shape != a["x"].shape and len(list((tmp_path / "repr").glob("*.npz"))) == 2


# ---------------------------------------------------------------- networks and losses


@pytest.mark.parametrize("kind", ["csi", "spectrogram", "pi"])
def test_model_shapes(csi, kind):
    cfg = small_cfgs(csi)[kind]
    model = build_model(cfg, csi.shape[1:], horizon=H)
    feats = episode_features(csi[:7], cfg)
    x = torch.from_numpy(feats["x"])
    side = torch.from_numpy(feats["side"]) if "side" in feats else None
    c = model.encoder(x, side)
    assert c.shape == (7, model.cfg.latent)
    np.testing.assert_allclose(c.mean(-1).detach(), 0, atol=1e-5)  # LayerNorm-ed latent
    h = torch.randn(7, H, 200)
    z = torch.randint(0, 32, (7, H, 32))
    assert model.rollout(c, h, z).shape == (7, H, model.cfg.latent)
    with torch.no_grad():
        p = model.predict_power(x, side, h, z)
    assert p.shape == (7, H + 1)
    assert float(p.min()) >= model.cfg.p_min_w and float(p.max()) <= model.cfg.p_max_w
    q = OnlineRepresentation(cfg, csi.shape[1:]).push(csi[0])
    fast = predict_step(model, q, h[0].numpy(), z[0].numpy())  # traced copy
    with torch.no_grad():
        ref = model.predict_power(
            torch.from_numpy(q["x"])[None], torch.from_numpy(q["side"])[None] if "side" in q else None, h[:1], z[:1]
        )[0, 1:]
    assert fast.shape == (H,)
    np.testing.assert_allclose(fast, ref.numpy(), rtol=1e-5, atol=1e-7)


def test_ema_update_formula():
    torch.manual_seed(0)
    m = WJEPA(WJEPAConfig(input_shape=(10,), horizon=2))
    with torch.no_grad():
        for p in m.encoder.parameters():
            p.add_(1.0)
    before = [p.clone() for p in m.target_encoder.parameters()]
    m.update_target(0.9)
    for pt, p0, po in zip(m.target_encoder.parameters(), before, m.encoder.parameters()):
        torch.testing.assert_close(pt, 0.9 * p0 + 0.1 * po)
    assert not any(p.requires_grad for p in m.target_encoder.parameters())


def test_unconditioned_predictor_ignores_latents():
    torch.manual_seed(0)
    m = WJEPA(WJEPAConfig(input_shape=(10,), horizon=2, conditioned=False))
    c = torch.nn.functional.layer_norm(torch.randn(4, 64), (64,))
    z = torch.randint(0, 32, (4, 2, 32))
    a = m.rollout(c, torch.randn(4, 2, 200), z)
    b = m.rollout(c, torch.randn(4, 2, 200), z)
    torch.testing.assert_close(a, b)


def _episodes(csi, cfg, rng, n=2):
    out = []
    for i in range(n):
        g = csi if i == 0 else csi[::-1].copy()
        f = episode_features(g, cfg)
        out.append(
            EpisodeData(
                f"e{i}",
                f["x"],
                f.get("side"),
                target_power(g, np.zeros(len(g), np.int64)).astype(np.float32),
                rng.standard_normal((len(g), H, 200)).astype(np.float16),
                rng.integers(0, 32, (len(g), H, 32)).astype(np.uint8),
            )
        )
    return out


def test_power_head_l1_loss_by_hand(csi, rng):
    cfg = small_cfgs(csi)["csi"]
    eps = _episodes(csi, cfg, rng)
    model = build_model(cfg, csi.shape[1:], horizon=H)
    b = WindowSampler(eps, H).batch(np.arange(8))
    tc = TrainConfig()
    _, metrics = batch_loss(model, b, tc)
    with torch.no_grad():
        side = None
        p_hat = model.predict_power(
            torch.from_numpy(b["x"][:, 0]), side, torch.from_numpy(b["h"]), torch.from_numpy(b["z"])
        ).numpy()
    assert metrics["L_P"] == pytest.approx(np.abs(p_hat - b["power"]).mean(), rel=1e-5)
    assert metrics["L_P_H"] == pytest.approx(np.abs(p_hat[:, -1] - b["power"][:, -1]).mean(), rel=1e-5)


@pytest.mark.parametrize("kind", ["csi", "pi"])
def test_loss_falls_on_a_tiny_dataset(csi, rng, kind):
    torch.manual_seed(0)
    cfg = small_cfgs(csi)[kind]
    eps = _episodes(csi, cfg, rng)
    model = build_model(cfg, csi.shape[1:], horizon=H)
    tr = Trainer(model, TrainConfig(batch=32, lr=2e-3), eps, [])
    tr.fit_normalization(eps)
    first = tr.run_epoch(np.random.default_rng(0))
    for _ in range(5):
        last = tr.run_epoch(np.random.default_rng(0))
    assert last["L_P"] < 0.7 * first["L_P"]
    assert last["loss"] < first["loss"]


# ---------------------------------------------------------------- baselines


def test_linear_ar_recovers_a_known_process():
    rng = np.random.default_rng(1)
    p = np.zeros(3000)
    for t in range(2, len(p)):
        p[t] = 0.6 * p[t - 1] + 0.3 * p[t - 2] + 0.05 + 0.01 * rng.standard_normal()
    coef = fit_linear_ar([p], 2, 1)
    np.testing.assert_allclose(coef[0], [0.6, 0.3, 0.05], atol=0.03)
    pred = predict_linear_ar(p, coef)
    assert pred[10, 0] == pytest.approx(coef[0] @ [p[10], p[9], 1.0])
    order, _ = select_ar([p[:2000]], [p[2000:]], 2)
    assert order >= 2


def test_last_value_and_horizon_errors_by_hand():
    p = np.array([1.0, 2.0, 4.0, 7.0])
    e = horizon_errors(p, predict_last_value(p, 2))
    np.testing.assert_array_equal(e, [[1.0, 3.0], [2.0, 5.0]])


# ---------------------------------------------------------------- training job, checkpoints, CLI


def test_train_checkpoint_round_trip_and_resume(tmp_path, monkeypatch):
    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path / "cache"))
    data, lat = synthetic_episode_files(tmp_path)
    cfg = ReprConfig(kind="spectrogram", window_length=24, segment_length=8, hop=4)
    tc = TrainConfig(epochs=2, batch=50)
    meta = train(data, lat, tmp_path / "a.pt", cfg, tc, horizon=H, val_episodes=1, seed=3)
    assert len(meta["history"]) == 2 and "val_L_P" in meta
    loaded = load_wjepa(tmp_path / "a.pt")
    assert loaded.repr_cfg == cfg and loaded.horizon == H
    ep = load_episode(data / "episode_0002.npz", lat / "episode_0002.npz", cfg, H)
    # resumed: one epoch, then one more from the checkpoint == two epochs straight
    train(data, lat, tmp_path / "b.pt", cfg, TrainConfig(epochs=1, batch=50), horizon=H, val_episodes=1, seed=3)
    train(data, lat, tmp_path / "b.pt", cfg, tc, horizon=H, val_episodes=1, seed=3, resume=True)
    np.testing.assert_allclose(
        predict_episode(load_wjepa(tmp_path / "b.pt").model, ep),
        predict_episode(loaded.model, ep),
        rtol=1e-5,
        atol=1e-7,
    )
    # weights_only loading refuses foreign objects
    torch.save({"format": "rfwm-wjepa/1", "x": object()}, tmp_path / "evil.pt")
    with pytest.raises(InputError):
        load_wjepa(tmp_path / "evil.pt")


def test_cli_train_and_eval_on_a_tiny_split(tmp_path, monkeypatch):
    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path / "cache"))
    data, lat = synthetic_episode_files(tmp_path, n=3)
    test_data, test_lat = synthetic_episode_files(tmp_path / "test", n=1, seed=50)
    runner = CliRunner()
    models = []
    for kind, cond in (("csi", "--condition"), ("pi", "--condition"), ("pi", "--no-condition")):
        out = tmp_path / f"w_{kind}{cond}.pt"
        res = runner.invoke(
            main,
            [
                "train-wjepa",
                "--repr",
                kind,
                cond,
                "--data",
                str(data),
                "--latents",
                str(lat),
                "-o",
                str(out),
                "--epochs",
                "1",
                "--window-length",
                "20",
                "--dim",
                "3",
                "--pixels",
                "6",
                "--val-episodes",
                "1",
                "--seed",
                "1",
            ],
        )
        assert res.exit_code == 0, res.output
        assert out.exists() and out.with_suffix(".json").exists()
        assert Path(str(out.with_suffix("")) + "_curves.png").exists()
        models += ["--model", str(out)]
    eval_dir = tmp_path / "eval"
    sweeps = tmp_path / "sweeps"
    sweeps.mkdir()
    rows = [{"value": v, "L_P_H": 0.01 * v, "L_P_H_std": 0.001, "T_G_ms": 0.1 * v} for v in (3, 5)]
    (sweeps / "sweep_pi_m.json").write_text(json.dumps({"repr": "pi", "param": "m", "rows": rows}))
    res = runner.invoke(
        main,
        [
            "eval-wjepa",
            *models,
            "--data",
            str(test_data),
            "--latents",
            str(test_lat),
            "--sweeps",
            str(tmp_path / "nothing_here"),
            "-o",
            str(eval_dir),
        ],
    )
    assert res.exit_code == 2 and "no sweep_" in res.output
    res = runner.invoke(
        main,
        [
            "eval-wjepa",
            *models,
            "--data",
            str(test_data),
            "--latents",
            str(test_lat),
            "--sweeps",
            str(sweeps),
            "-o",
            str(eval_dir),
        ],
    )
    assert res.exit_code == 0, res.output
    m = json.loads((eval_dir / "metrics.json").read_text())
    for name in ("csi", "pi", "pi_unconditioned", "last_value", "linear_ar"):
        assert len(m[name]["L_P"]) == 5 and all(v >= 0 for v in m[name]["L_P"])
    assert m["pi"]["T_G_ms"] > 0 and m["csi"]["step_ms"] > 0
    assert [r["value"] for r in m["sweeps"]["pi_m"]] == [3, 5]
    for png in ("prediction_error.png", "error_boxes.png", "power_trace.png", "sweeps.png"):
        assert (eval_dir / png).stat().st_size > 1000


def test_train_spec_is_the_home_of_the_training_defaults():
    from rfwm.experiments.wjepa import TrainWJEPASpec
    from rfwm.infra.model_registry import shipped_model

    spec = TrainWJEPASpec().validate()
    assert spec.train_config() == TrainConfig()
    assert spec.repr_config() == ReprConfig().validate()  # hop None: L/2, pixel size 1/pixels
    shipped = json.loads(shipped_model("wjepa_csi").with_suffix(".json").read_text())["params"]
    assert shipped["train"] == TrainConfig().to_dict() and shipped["horizon"] == spec.horizon
    cell = TrainWJEPASpec.from_dict(
        {
            "repr": "spectrogram",
            "data": "d",
            "latents": "l",
            "segment_length": 8,
            "epochs": 10,
            "condition": False,
            "seed": 1,
        }
    ).validate()
    assert cell.repr_config().hop == 4 and cell.train_config().epochs == 10 and not cell.condition
    with pytest.raises(InputError, match="--lr"):
        TrainWJEPASpec(lr=0.0).validate()
    with pytest.raises(InputError, match="unknown TrainWJEPASpec field"):
        TrainWJEPASpec.from_dict({"L": 8})


def test_train_and_evaluate_as_library_calls(tmp_path, monkeypatch):
    from rfwm.experiments.wjepa import EvalWJEPASpec, TrainWJEPASpec, evaluate_wjepa, predictor_names, train_wjepa

    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path / "cache"))
    data, lat = synthetic_episode_files(tmp_path, n=3)
    test_data, test_lat = synthetic_episode_files(tmp_path / "test", n=1, seed=50)
    spec = TrainWJEPASpec.from_dict(
        {"data": data, "latents": lat, "epochs": 2, "val_episodes": 1, "seed": 1}
    ).validate()
    done, epochs = [], []
    result = train_wjepa(spec, tmp_path / "w.pt", progress=done.append, on_epoch=epochs.append)
    assert [e["epoch"] for e in epochs] == [1, 2] and sum(done) > 0 and all(n >= 0 for n in done)
    assert len(result["val_L_P"]["wjepa"]) == spec.horizon and result["params"]["conditioned"]
    side = json.loads((tmp_path / "w.json").read_text())
    assert side["params"]["spec"] == spec.to_dict() and side["results"]["best_epoch"] == result["best_epoch"]
    metrics = evaluate_wjepa(
        EvalWJEPASpec(model=(tmp_path / "w.pt",), data=test_data, latents=test_lat).validate(), tmp_path / "eval"
    )
    assert predictor_names(metrics) == ["csi", "last_value", "linear_ar"] and metrics["summary"]["best"] == "csi"
    with pytest.raises(InputError, match="both --data and --latents"):
        EvalWJEPASpec(data=test_data).validate()


def test_cli_errors_are_one_line(tmp_path, monkeypatch):
    monkeypatch.setenv("RFWM_CACHE_DIR", str(tmp_path / "cache"))
    data, lat = synthetic_episode_files(tmp_path, n=2)
    (lat / "episode_0001.npz").unlink()
    runner = CliRunner()
    res = runner.invoke(main, ["train-wjepa", "--data", str(data), "--latents", str(lat), "-o", str(tmp_path / "m.pt")])
    assert res.exit_code == 2 and "episode_0001.npz: missing latents" in res.output
    res = runner.invoke(
        main,
        [
            "train-wjepa",
            "--repr",
            "spectrogram",
            "--segment-length",
            "128",
            "--data",
            str(data),
            "--latents",
            str(lat),
            "-o",
            str(tmp_path / "m.pt"),
        ],
    )
    assert res.exit_code == 2 and "exceeds the window length" in res.output
    (data / "episode_0000.npz").write_bytes(b"not a zip")
    synthetic_episode_files(tmp_path / "x", n=1)
    res = runner.invoke(
        main,
        [
            "train-wjepa",
            "--data",
            str(data),
            "--latents",
            str(tmp_path / "x" / "latents"),
            "-o",
            str(tmp_path / "m.pt"),
        ],
    )
    assert res.exit_code == 2 and "error:" in res.output and "Traceback" not in res.output
    res = runner.invoke(main, ["eval-wjepa", "--model", str(tmp_path / "none.pt"), "-o", str(tmp_path / "e")])
    assert res.exit_code == 2 and "none.pt: expected a rfwm-wjepa/1 checkpoint, got no such checkpoint" in res.output
    res = runner.invoke(main, ["eval-wjepa", "--data", str(data), "-o", str(tmp_path / "e")])
    assert res.exit_code == 2 and "both --data and --latents" in res.output
