"""W-JEPA speed: per-control-step inference including the representation update, and
training time per epoch.

Anchors (measured in the same run): for the representation update, recomputing q_t from
the whole window with the reference libraries (scipy.signal.spectrogram; ripser + persim
per site); for the network part (encode + H = 5 forecast, one numba call), the same
model's eager PyTorch forward; for the whole step, the 35 ms control step and the
1 ms budget.
Per-step rows: median over 300 consecutive steps of a collected E1 lap (synthetic CSI if
`data/e1_pid_eps` is absent), 1 thread, the shipped models (fresh ones if absent), in 5
rounds (each with its own freshly warmed state): the table gives the best round's median
(the timeit convention: slower rounds are interference from the VM's host, which drifts
~1.6x within an hour here) and, beside it, the median over all rounds' steps.
Training: median seconds per update (batch 100, H = 5) x updates per epoch of the
shipped training set (16 laps, 2 held out for validation).
Run: ``.venv/bin/python benchmarks/bench_wjepa.py``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from rfwm.infra.model_registry import shipped_model

ROOT = Path(__file__).resolve().parent.parent
STEP_MS = 35.0
SOURCE = ""


def _csi_and_latents():
    """The CSI of a collected E1 lap (the first that exists), else synthetic CSI."""
    global SOURCE
    for name in ("e1_pid_eps", "e1_vae_eps", "e1_few"):
        ep = ROOT / "data" / name / "episode_0000.npz"
        if ep.exists():
            with np.load(ep, allow_pickle=False) as z:
                csi = z["csi"][:430]
            SOURCE = f"data/{name}/episode_0000.npz"
            break
    else:
        from rfwm.synthetic import example_csi

        csi = example_csi(n_steps=430, seed=0)[0]
        SOURCE = "synthetic CSI (rfwm.synthetic.example_csi, seed 0)"
    rng = np.random.default_rng(0)
    n = csi.shape[0]
    return csi, rng.standard_normal((n, 5, 200)).astype(np.float32), rng.integers(0, 32, (n, 5, 32)).astype(np.uint8)


ROUNDS = 5


def _median_ms(fn, items) -> float:
    ts = []
    for it in items:
        t0 = time.perf_counter()
        fn(it)
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def _rounds_ms(make, items, rounds: int = ROUNDS) -> tuple[float, float]:
    """(best round's median, median over all rounds) in ms of ``fn(item)`` over ``items``,
    with a fresh ``fn = make()`` per round (stateful steps start each round alike)."""
    meds, every = [], []
    for _ in range(rounds):
        fn = make()
        ts = []
        for it in items:
            t0 = time.perf_counter()
            fn(it)
            ts.append(time.perf_counter() - t0)
        meds.append(float(np.median(ts)))
        every += ts
    return 1e3 * min(meds), 1e3 * float(np.median(every))


def _eager_step(model, q, h, z):
    """The anchor for the network part: ``model.predict_power`` in eager PyTorch, batch 1."""
    x = torch.from_numpy(np.ascontiguousarray(q["x"], np.float32))[None]
    side = torch.from_numpy(np.ascontiguousarray(q["side"], np.float32))[None] if "side" in q else None
    return model.predict_power(x, side, torch.from_numpy(h)[None], torch.from_numpy(z.astype(np.int64))[None])


def _reference_update(kind, cfg, csi):
    """The anchor: q_t recomputed from the window with scipy / ripser + persim."""
    import persim
    import ripser
    import scipy.signal

    from rfwm.representations import delay_embedding
    from rfwm.wjepa.features import site_gain_db

    tau = cfg.window_length
    if kind == "spectrogram":

        def f(t):
            win = csi[t - tau + 1 : t + 1]
            series = np.moveaxis(win.reshape(tau, win.shape[1], -1), 0, -1)
            s = scipy.signal.spectrogram(
                series,
                window="hann",
                nperseg=cfg.segment_length,
                noverlap=cfg.segment_length - cfg.hop,
                detrend=False,
                return_onesided=False,
                axis=-1,
            )[2]
            return 10 * np.log10(np.maximum(np.fft.fftshift(s.mean(axis=1), axes=-2), 1e-13))

        return f
    imager = persim.PersistenceImager(
        birth_range=cfg.birth_range,
        pers_range=cfg.pers_range,
        pixel_size=cfg.pixel_size,
        kernel_params={"sigma": cfg.pixel_size**2},
    )
    gains = site_gain_db(csi)

    def f(t):
        out = []
        for s in range(gains.shape[1]):
            dg = ripser.ripser(delay_embedding(gains[t - tau + 1 : t + 1, s], cfg.dim, cfg.delay), maxdim=1)["dgms"]
            out.append([imager.transform(d[np.isfinite(d[:, 1])]) for d in dg])
        return out

    return f


def main():
    from rfwm.wjepa.features import OnlineRepresentation, ReprConfig, fit_pi_grid
    from rfwm.wjepa.model_io import build_model, load_wjepa, predict_step
    from rfwm.wjepa.trainer import TrainConfig, batch_loss

    torch.set_num_threads(1)
    csi, h, z = _csi_and_latents()
    steps = range(130, 430 if csi.shape[0] >= 430 else csi.shape[0])
    rows = []
    train_rows = []
    for kind in ("csi", "spectrogram", "pi"):
        path = shipped_model(f"wjepa_{kind}")
        if path.exists():
            loaded = load_wjepa(path)
            model, cfg = loaded.model, loaded.repr_cfg
        else:
            cfg = ReprConfig(kind=kind)
            if kind == "pi":
                cfg = fit_pi_grid([csi], cfg)
            model = build_model(cfg, csi.shape[1:])

        def warmed():
            rep = OnlineRepresentation(cfg, csi.shape[1:])
            for t in range(steps.start):
                rep.push(csi[t])
            return rep

        def update_fn():
            rep = warmed()
            return lambda t: rep.push(csi[t])

        def step_fn():
            rep = warmed()
            return lambda t: predict_step(model, rep.push(csi[t]), h[t], z[t])

        upd_ms = _rounds_ms(update_fn, steps)
        with torch.no_grad():
            step_ms = _rounds_ms(step_fn, steps)
        if kind != "csi":
            ref = _reference_update(kind, cfg, csi)
            ref_ms = _rounds_ms(lambda: ref, list(steps)[:100])
            rows.append((f"{kind}: q_t update", "recompute window (scipy / ripser+persim)", ref_ms, upd_ms))
        else:
            rows.append((f"{kind}: q_t update", "35 ms control step", (STEP_MS, STEP_MS), upd_ms))
        # the network part alone: the numba step against the same model's eager PyTorch forward
        rep2 = warmed()
        qs = {t: rep2.push(csi[t]) for t in steps}
        with torch.no_grad():
            net_ms = _rounds_ms(lambda: lambda t: predict_step(model, qs[t], h[t], z[t]), steps)
            eager_ms = _rounds_ms(lambda: lambda t: _eager_step(model, qs[t], h[t], z[t]), steps)
        rows.append(
            (f"{kind}: encode + H=5 prediction (numba step)", "PyTorch eager forward, same model", eager_ms, net_ms)
        )
        rows.append(
            (f"{kind}: q_t update + encode + H=5 prediction", "35 ms control step", (STEP_MS, STEP_MS), step_ms)
        )
        rows.append((f"{kind}: q_t update + encode + H=5 prediction", "1 ms budget", (1.0, 1.0), step_ms))
        # training: one update on a batch of real-shaped inputs
        from rfwm.wjepa.features import episode_features

        feats = episode_features(csi[:300], cfg)
        rng = np.random.default_rng(0)
        idx = rng.integers(0, 294, 100)
        b = {
            "x": np.stack([feats["x"][i : i + 6] for i in idx]),
            "side": np.stack([feats["side"][i : i + 6] for i in idx]) if "side" in feats else None,
            "power": rng.uniform(0.01, 0.1, (100, 6)).astype(np.float32),
            "h": h[idx],
            "z": z[idx],
        }
        train_model = build_model(cfg, csi.shape[1:])
        opt = torch.optim.AdamW(list(train_model.trainable_parameters()), lr=1e-3)
        tc = TrainConfig()

        def update(_):
            loss, _m = batch_loss(train_model, b, tc)
            opt.zero_grad()
            loss.backward()
            opt.step()
            train_model.update_target(tc.ema)

        update(0)
        upd = _median_ms(update, range(15))
        n_updates = 23_000 // 100  # ~23 k training starts in the 14 training laps
        train_rows.append((kind, upd, upd * n_updates / 1e3))
    print(
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, Python {platform.python_version()}, "
        f"torch {torch.__version__}; 1 thread; medians; CSI: {SOURCE}.\n"
    )
    print(
        f"| case | anchor | anchor ms | rfwm ms (best of {ROUNDS} rounds) | ratio | rfwm ms (all rounds) | ratio (all rounds) |"
    )
    print("|---|---|---|---|---|---|---|")
    for case, anchor, (a, a_all), (r, r_all) in rows:
        print(f"| {case} | {anchor} | {a:.3f} | {r:.3f} | {a / r:.1f}x | {r_all:.3f} | {a_all / r_all:.1f}x |")
    print("\n| representation | ms per update (batch 100, H=5) | s per epoch (230 updates) |")
    print("|---|---|---|")
    for kind, upd, ep in train_rows:
        print(f"| {kind} | {upd:.1f} | {ep:.1f} |")


if __name__ == "__main__":
    from results import capture  # benchmarks/results.py: the tables as JSON

    with capture("wjepa"):
        main()
