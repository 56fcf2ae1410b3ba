"""Closed loop: link arithmetic by hand, the scheduler's rules, short runs of every
controller and scenario on a small atlas, metrics keys and units, report building."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from rfwm.cli.main import main
from rfwm.experiments.report import LINK_METRIC_KEYS, METRIC_KEYS
from rfwm.infra.errors import InputError
from rfwm.infra.model_registry import shipped_model
from rfwm.link.model import IMAGE_BITS, LATENT_BITS, VIT_TOKEN_BITS, LinkConfig, downlink_latency_s, uplink
from rfwm.link.power import BOLTZMANN, PowerConfig
from rfwm.link.scheduling import AlwaysTransmit, PredictiveScheduler, SchedulerConfig

HANDOVER_STEPS = 900  # E3 steps of the PID lap that include the first change of serving AP


def flat_channel(gain: float, m: int = 8, k: int = 16) -> np.ndarray:
    """CSI (M, K) with |g|^2 = gain on every antenna and subcarrier."""
    return np.full((m, k), np.sqrt(gain), np.complex128)


def test_uplink_energy_and_latency_by_hand():
    cfg = PowerConfig()
    noise = BOLTZMANN * 290 * 20e6 * 10**0.9 * 10**3.2  # kTBF x link margin
    g = 1e-6
    beta = 8 * g / noise  # MRC SNR per watt, same on all subcarriers
    # every subcarrier equal: (B/K) K log2(1 + p beta) = R  ->  p = (2^(R/B) - 1) / beta
    p_exact = (2 ** (cfg.target_rate_bps / cfg.bandwidth_hz) - 1) / beta
    assert cfg.p_min_w < p_exact < cfg.p_max_w
    tx = uplink(flat_channel(g), LATENT_BITS, cfg)
    assert tx.power_w == pytest.approx(p_exact, rel=1e-6)
    assert tx.rate_bps == pytest.approx(cfg.target_rate_bps, rel=1e-6)
    assert tx.latency_s == pytest.approx(LATENT_BITS / cfg.target_rate_bps, rel=1e-6)
    assert tx.energy_j == pytest.approx(p_exact * LATENT_BITS / cfg.target_rate_bps, rel=1e-6)
    assert tx.delivered
    img = uplink(flat_channel(g), IMAGE_BITS, cfg)
    assert img.latency_s == pytest.approx(0.5e-3, rel=1e-6)  # the target: one frame per 0.5 ms
    assert img.energy_j / tx.energy_j == pytest.approx(IMAGE_BITS / LATENT_BITS, rel=1e-9)
    # a weak channel: power clipped at p_max, rate below the target, latency longer
    weak = uplink(flat_channel(1e-9), IMAGE_BITS, cfg)
    rate = 20e6 * np.log2(1 + cfg.p_max_w * 8e-9 / noise)
    assert weak.power_w == cfg.p_max_w
    assert weak.rate_bps == pytest.approx(rate, rel=1e-6)
    assert weak.latency_s == pytest.approx(IMAGE_BITS / rate, rel=1e-6)
    # no channel at all: never delivered, the radio burns p_max for the whole deadline
    dead = uplink(np.zeros((8, 16), np.complex128), LATENT_BITS, cfg)
    assert not dead.delivered and dead.energy_j == pytest.approx(cfg.p_max_w * LinkConfig().deadline_s)
    dl = downlink_latency_s(flat_channel(g), cfg)
    assert dl == pytest.approx(64 / (20e6 * np.log2(1 + 0.2 * beta)), rel=1e-6)


def test_scheduler_rules():
    s = PredictiveScheduler(SchedulerConfig(min_skips=1, max_skips=3))
    assert s.decide(0.5, np.array([0.1, 0.1, 0.1])) == (True, "max_skips")  # first step
    s.record(True)
    assert s.decide(0.01, np.array([0.5, 0.5, 0.5])) == (False, "min_skips")
    s.record(False)
    assert s.decide(0.3, np.array([0.2, 0.5, 0.5])) == (False, "defer")  # cheaper slot ahead
    s.record(False)
    # one skip left before the bound: only p_hat_{t+1} counts
    assert s.decide(0.3, np.array([0.4, 0.01, 0.01])) == (True, "cheapest")
    s.record(True)
    s.record(False)
    s.record(False)
    s.record(False)
    assert s.decide(9.0, np.array([0.0, 0.0, 0.0])) == (True, "max_skips")
    u = PredictiveScheduler(SchedulerConfig(min_skips=2, max_skips=4, uncertainty_threshold=1.0))
    u.record(True)
    assert u.decide(1.0, np.ones(4), uncertainty=1.5) == (True, "uncertainty")
    assert u.decide(1.0, np.ones(4), uncertainty=0.5) == (False, "min_skips")
    m = PredictiveScheduler(SchedulerConfig(min_skips=0, max_skips=4, margin=0.1))
    m.record(True)
    assert m.decide(1.05, np.array([1.0, 2.0]))[0] and not m.decide(1.2, np.array([1.0, 2.0]))[0]
    n = PredictiveScheduler(SchedulerConfig(min_skips=0, max_skips=4, margin=-0.1))
    n.record(True)
    assert n.decide(1.0, np.array([1.05, 2.0])) == (False, "defer")  # cheapest, but not by 10 %
    assert n.decide(0.9, np.array([1.05, 2.0])) == (True, "cheapest")
    assert AlwaysTransmit().decide(1.0) == (True, "always")
    with pytest.raises(InputError):
        SchedulerConfig(min_skips=3, max_skips=2).validate()
    with pytest.raises(InputError):
        SchedulerConfig(margin=-1.0).validate()


@pytest.mark.slow
@pytest.mark.parametrize(
    "scenario,controller,extra",
    [
        ("E1", "proposed", []),
        ("E1", "always", []),
        ("E1", "dqn", []),
        ("E1", "pid", []),
        ("E1", "pid", ["--link", "ideal"]),
        ("E2", "proposed", []),
        ("E3", "proposed", []),
        ("E4", "proposed", ["--carrier", "2.6e9"]),
        ("E5", "proposed", ["--repr", "pi"]),
        ("E5", "proposed", ["--repr", "spectrogram", "--no-overlap"]),
        ("E6", "proposed", ["--losses", "3", "--loss-start", "5"]),
        ("E6", "vit", ["--losses", "3", "--loss-start", "5"]),
    ],
)
def test_short_closed_loop_runs(cache, tmp_path, scenario, controller, extra):
    out = tmp_path / "run"
    res = CliRunner().invoke(
        main,
        [
            "closed-loop",
            "--scenario",
            scenario,
            "--controller",
            controller,
            *extra,
            "--max-steps",
            "40",
            "--spacing",
            "0.4",
            "-o",
            str(out),
            "--seed",
            "3",
        ],
    )
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    for k in METRIC_KEYS:
        assert k in m
    assert m["steps"] == 40 and m["completion_time_s"] is None and 0 <= m["lap_completion"] < 1
    assert 1 <= m["uplink_rounds"] <= 40 and m["uplink_energy_J"] > 0
    trace = np.genfromtxt(out / "trace.csv", delimiter=",", names=True, dtype=None, encoding=None)
    assert len(trace) == 40 and int(trace["rho"].sum()) == m["uplink_rounds"]
    assert float(trace["energy_J"].sum()) == pytest.approx(m["uplink_energy_J"], rel=1e-4)
    bits = {"proposed": LATENT_BITS, "always": LATENT_BITS, "vit": VIT_TOKEN_BITS}.get(controller, IMAGE_BITS)
    rho, ok = trace["rho"] == 1, trace["delivered"] == 1
    lat = trace["uplink_latency_ms"][ok]
    if "ideal" in extra:  # payload / rate: one frame per 0.5 ms unless p_t was clipped
        slot = 1e3 * bits / PowerConfig().target_rate_bps
        assert np.all(lat >= slot * (1 - 1e-5)) and np.median(lat) == pytest.approx(slot, rel=1e-3)
        assert m["link"] == "ideal" and m["uplink_mean_mcs"] is None
    else:  # NR: whole 0.5 ms slots within the 35 ms deadline, an MCS for every packet sent
        assert np.all((lat >= 0.5 - 1e-6) & (lat <= 35 + 1e-6))
        np.testing.assert_allclose(lat / 0.5, np.round(lat / 0.5), atol=1e-4)
        assert m["link"] == "nr" and np.all(trace["ul_mcs"][rho] >= 0) and m["uplink_mean_mcs"] is not None
    for k in LINK_METRIC_KEYS:
        assert k in m
    assert m["uplink_packets_delivered"] + m["uplink_packets_lost"] == m["uplink_rounds"]
    assert m["uplink_packets_delivered"] == m["delivered_rounds"] == int(ok.sum())
    assert m["downlink_packets_delivered"] + m["downlink_packets_lost"] == 40
    if controller in ("always", "dqn", "pid", "vit"):
        assert m["uplink_rounds"] == 40
    if scenario == "E6":
        assert m["delivered_rounds"] <= m["uplink_rounds"] - 3
    if controller == "proposed":
        assert np.isfinite(trace["p_hat_1"][1:]).all() and m["power_prediction_L1_W"] is not None
    assert m["overlap"] is (controller == "proposed" and "--no-overlap" not in extra)
    for png in ("trajectory.png", "power.png"):
        assert (out / png).stat().st_size > 1000


@pytest.mark.slow
def test_closed_loop_renders_only_the_frames_it_sends(cache):
    """The loop renders a camera frame only for delivered uplinks (a controller without a
    robot-side camera pipeline), and leaves the env's camera mode as it found it."""
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.experiments.controllers import LatentController
    from rfwm.experiments.loop import simulate
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv
    from rfwm.wjepa.model_io import load_wjepa

    env = RoadLoopEnv("E1", grid=GridConfig(spacing=0.4))
    ctrl = LatentController(
        model_from_checkpoint(shipped_model("cjepa_e1"))[0],
        load_wjepa(shipped_model("wjepa_csi")),
        PredictiveScheduler(SchedulerConfig()),
    )
    renders = []
    render = env.world.render
    env.world.render = lambda *a, **k: renders.append(1) or render(*a, **k)
    out = simulate(env, ctrl, seed=2, max_steps=60)
    env.close()
    assert env.defer_camera is False
    delivered = int(out["trace"]["delivered"].sum())
    assert 0 < delivered < 60 and len(renders) == delivered


def test_report_builds_tables(tmp_path):
    runs = tmp_path / "runs"
    base = {
        "total_reward": 800.0,
        "uplink_rounds": 1000,
        "uplink_energy_J": 0.002,
        "uplink_latency_ms": 0.02,
        "downlink_latency_ms": 0.0003,
        "lap_completion": 1.0,
        "repr": None,
        "losses": 0,
        "link": "nr",
        "uplink_packets_delivered": 990,
        "uplink_packets_lost": 10,
        "uplink_bler": 0.05,
        "uplink_mean_mcs": 20.0,
        "uplink_harq_retx": 40,
        "uplink_latency_p50_ms": 0.5,
        "uplink_latency_p99_ms": 2.5,
    }
    cases = [
        ("E1", "proposed", "csi", 0, 50.0),
        ("E1", "proposed", "csi", 1, 52.0),
        ("E1", "dqn", None, 0, 55.0),
        ("E3", "pid", None, 0, None),
        ("E6", "proposed", "csi", 0, 51.0),
    ]
    cases += [
        ("E7", "proposed", "csi", 0, 60.0),
        ("E7", "proposed", "csi", 0, None),
        ("E8", "proposed", "csi", 0, 70.0),
    ]
    for i, (sc, ctrl, rep, seed, t) in enumerate(cases):
        d = runs / f"r{i}"
        d.mkdir(parents=True)
        m = dict(
            base,
            scenario=sc,
            controller=ctrl,
            repr=rep,
            seed=seed,
            completion_time_s=t,
            lap_completion=1.0 if t else 0.5,
            losses=4 if sc == "E6" else 0,
        )
        cfg = {"carrier": None}
        if sc in ("E7", "E8"):
            m["adapt"] = t is not None
            cfg["resilience"] = {"ratio": 0.1, "epochs": 5}
        (d / "metrics.json").write_text(json.dumps(m))
        (d / "config.json").write_text(json.dumps(cfg))
    res = CliRunner().invoke(main, ["report", str(runs), "-o", str(tmp_path / "rep")])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "E1 overall performance" in md and "51.00 ± 1.00" in md and "E3 AP handover" in md and "E6" in md
    assert "proposed (csi, adapt)" in md and "proposed (csi, no adapt)" in md and "adapt r=0.1 E=5" in md
    assert "## Link layer" in md and "| E1 | proposed (csi) | 2 | uplink | 990.0 | 10.0 | 0.0500 | 20.0 | 40.0 |" in md
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    e1p = next(r for r in summary["rows"] if r["scenario"] == "E1" and r["controller"] == "proposed")
    assert e1p["runs"] == 2 and e1p["completion_time_s"] == pytest.approx(51.0)
    assert (tmp_path / "rep" / "energy_time.png").stat().st_size > 1000
    res = CliRunner().invoke(main, ["report", str(tmp_path / "empty"), "-o", str(tmp_path / "rep2")])
    assert res.exit_code == 2 and "no metrics.json" in res.output


@pytest.mark.slow
def test_closed_loop_without_precomputed_gains_gives_the_same_run(cache):
    """The loop reuses the env's per-step MRC gains for the link rates; an env that does not
    provide them (``info`` without ``mrc_gains``) gives the very same run."""
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.experiments.controllers import LatentController
    from rfwm.experiments.loop import simulate
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv
    from rfwm.wjepa.model_io import load_wjepa

    cj, wj = model_from_checkpoint(shipped_model("cjepa_e1"))[0], load_wjepa(shipped_model("wjepa_csi"))

    def run(strip):
        env = RoadLoopEnv("E1", grid=GridConfig(spacing=0.4))
        if strip:
            observe = env._observe

            def without_gains(*a, **k):
                obs, info = observe(*a, **k)
                info.pop("mrc_gains")
                return obs, info

            env._observe = without_gains
        out = simulate(env, LatentController(cj, wj, PredictiveScheduler(SchedulerConfig())), seed=3, max_steps=40)
        env.close()
        return out

    a, b = run(False), run(True)
    assert a["metrics"] == b["metrics"]
    for k in a["trace"]:
        np.testing.assert_array_equal(a["trace"][k], b["trace"][k])


@pytest.mark.slow
def test_overlapped_imagination_gives_the_same_run(cache):
    """The proposed controller's background imagination (the default) changes nothing in
    the run, takes the forecast from the worker, and leaves no thread behind."""
    import threading

    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.experiments.controllers import LatentController
    from rfwm.experiments.loop import simulate
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv
    from rfwm.wjepa.model_io import load_wjepa

    cj, wj = model_from_checkpoint(shipped_model("cjepa_e1"))[0], load_wjepa(shipped_model("wjepa_csi"))

    def run(overlap):
        env = RoadLoopEnv("E1", grid=GridConfig(spacing=0.4))
        ctrl = LatentController(cj, wj, PredictiveScheduler(SchedulerConfig()), overlap=overlap)
        calls = []
        imagine_raw = ctrl.agent.fast.imagine_raw
        ctrl.agent.fast.imagine_raw = lambda *a: calls.append(1) or imagine_raw(*a)
        out = simulate(env, ctrl, seed=3, max_steps=50)
        env.close()
        return out, len(calls), ctrl

    (a, calls_a, _), (b, calls_b, ctrl) = run(False), run(True)
    assert a["metrics"] == b["metrics"] and a["reasons"] == b["reasons"]
    np.testing.assert_array_equal(a["p_hat"], b["p_hat"])
    for k in a["trace"]:
        np.testing.assert_array_equal(a["trace"][k], b["trace"][k])
    assert calls_a >= 50 and calls_b <= 2  # the overlapped run's rollouts came from the worker
    assert ctrl.agent._worker is None
    assert not any(t.name == "rfwm-cjepa-imagination" for t in threading.enumerate())


def test_overlap_needs_two_cpus(monkeypatch):
    import rfwm.experiments.controllers as cl
    from rfwm.cjepa.networks import CJEPA, CJEPAConfig

    model = CJEPA(CJEPAConfig(depth=4, embed=32, deter=24, hidden=24, groups=4, classes=4))
    monkeypatch.setattr(cl, "usable_cpus", lambda: 1)
    assert cl.LatentController(model, overlap=True).overlap is False
    monkeypatch.setattr(cl, "usable_cpus", lambda: 2)
    assert cl.LatentController(model, overlap=True).overlap is True
    assert cl.LatentController(model, overlap=False).overlap is False
    assert cl.usable_cpus() >= 1


@pytest.mark.slow
def test_handover_window_loses_exactly_the_packets_inside_it(cache):
    """E3 on the NR link: after every change of serving AP, the interruption's steps lose
    every uplink and downlink packet; outside those windows only the link's own errors do."""
    from rfwm.experiments.controllers import HoldingController
    from rfwm.experiments.loop import simulate
    from rfwm.link.registry import make_link
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv

    env = RoadLoopEnv("E3", action_mode="continuous", grid=GridConfig(spacing=0.4), max_steps=HANDOVER_STEPS)
    try:
        link = make_link("nr", env)
        out = simulate(env, HoldingController("pid", env), seed=0, max_steps=HANDOVER_STEPS, link=link)
    finally:
        env.close()
    tr, m = out["trace"], out["metrics"]
    serving = tr["serving_ap"].astype(int)
    changes = np.flatnonzero(np.diff(serving) != 0) + 1
    assert m["handovers"] == len(changes) >= 1
    window = np.zeros(len(serving), bool)
    for t in changes:
        window[t : t + link.handover.interruption_steps] = True
    np.testing.assert_array_equal(tr["outage"].astype(bool), window)
    assert not tr["delivered"][window].any() and not tr["dl_delivered"][window].any()
    assert (tr["ul_lost"][window] == tr["rho"][window]).all()  # every attempt inside is lost
    outside = ~window & (tr["rho"] == 1)
    assert tr["delivered"][outside].sum() == outside.sum() - tr["ul_lost"][outside].sum()
    assert m["uplink_packets_lost"] == int(tr["ul_lost"].sum()) >= int(window.sum())
    assert m["downlink_packets_lost"] == int(len(serving) - tr["dl_delivered"].sum())
