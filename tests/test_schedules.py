"""Uplink schedules other than W-JEPA's: the fixed period, the last-value, linear-AR and
oracle forecasts, the seed sets, the bootstrap intervals and the schedule study's table."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from scipy.stats import bootstrap

from rfwm.cli.main import main
from rfwm.experiments.intervals import BOOTSTRAP_SEED, RESAMPLES, mean_interval, paired_saving
from rfwm.experiments.report import schedule_label
from rfwm.experiments.schedule_study import GOAL_SAVING, schedule_rows
from rfwm.experiments.seeds import CALIBRATION_SEEDS, EVALUATION_SEEDS, check_seed_sets, evaluation_seeds, seed_role
from rfwm.infra.errors import InputError
from rfwm.link.forecasters import ARConfig, LastValueForecaster, LinearARForecaster
from rfwm.link.scheduling import PeriodicScheduler


def _run_pattern(s, steps, lost=()):
    s.reset()
    out = []
    for t in range(steps):
        rho, _ = s.decide(1.0)
        s.record(rho and t not in lost)
        out.append(int(rho))
    return out


def test_periodic_schedule_transmits_every_kth_step_and_retries_a_loss():
    assert _run_pattern(PeriodicScheduler(1), 5) == [1, 1, 1, 1, 1]
    assert _run_pattern(PeriodicScheduler(3), 9) == [1, 0, 0, 1, 0, 0, 1, 0, 0]
    # the packet of step 3 is lost: step 4 tries again, the period restarts from there
    assert _run_pattern(PeriodicScheduler(3), 9, lost={3}) == [1, 0, 0, 1, 1, 0, 0, 1, 0]
    with pytest.raises(InputError, match="period"):
        PeriodicScheduler(0)


def test_last_value_forecast_repeats_the_current_power():
    f = LastValueForecaster(3)
    np.testing.assert_array_equal(f.forecast(2e-3), [2e-3] * 3)


def test_linear_ar_forecast_recovers_an_ar_process():
    """On a noiseless AR(2) of log p with an intercept (a sustained oscillation about
    -6), the least-squares fit is exact, so the iterated forecast is the process's own
    continuation."""
    w, c = 0.3, -6.0
    a1, a2 = 2 * np.cos(w), -1.0
    a0 = c * (1 - a1 - a2)
    y = [c + 0.5, c + 0.5 * np.cos(w)]
    for _ in range(120):
        y.append(a0 + a1 * y[-1] + a2 * y[-2])
    y = np.asarray(y)
    f = LinearARForecaster(4, ARConfig(order=2, window=40))
    f.reset()
    for v in y[:100]:
        p_hat = f.forecast(float(np.exp(v)))
    np.testing.assert_allclose(np.log(p_hat), y[100:104], rtol=0, atol=1e-8)
    # too little history: the last value
    g = LinearARForecaster(2, ARConfig(order=3, window=64))
    g.reset()
    np.testing.assert_array_equal(g.forecast(5e-3), [5e-3, 5e-3])
    with pytest.raises(InputError, match="window"):
        ARConfig(order=4, window=9).validate()


def test_seed_sets_are_disjoint_and_evaluation_seeds_are_enough():
    check_seed_sets()
    assert not set(CALIBRATION_SEEDS) & set(EVALUATION_SEEDS)
    assert evaluation_seeds(8) == EVALUATION_SEEDS[:8]
    assert seed_role(CALIBRATION_SEEDS[0]) == "calibration" and seed_role(EVALUATION_SEEDS[0]) == "evaluation"
    with pytest.raises(InputError, match="evaluation seeds"):
        evaluation_seeds(3)


def test_intervals_match_scipy_bootstrap():
    rng = np.random.default_rng(5)
    v = rng.normal(52.0, 3.0, size=8)
    mean, lo, hi = mean_interval(list(v) + [None])
    ref = bootstrap(
        (v,), np.mean, n_resamples=RESAMPLES, method="percentile", random_state=BOOTSTRAP_SEED
    ).confidence_interval
    assert mean == pytest.approx(v.mean()) and (lo, hi) == pytest.approx((ref.low, ref.high))
    assert lo < mean < hi
    assert mean_interval([1.0]) == (1.0, None, None) and mean_interval([2.0, 2.0]) == (2.0, 2.0, 2.0)
    assert mean_interval([None]) == (None, None, None)


def test_paired_saving_uses_the_seed_pairs():
    """Two schedules that share each seed's luck: the paired interval of the saving is tight
    although each schedule's own spread is wide."""
    rng = np.random.default_rng(1)
    luck = rng.uniform(1.0, 3.0, size=10)
    b = luck * 2.0
    a = luck * 1.5 * (1 + 0.01 * rng.standard_normal(10))
    s, lo, hi = paired_saving(a, b)
    assert s == pytest.approx(1 - a.mean() / b.mean())
    assert lo <= s <= hi and hi - lo < 0.03 and lo == pytest.approx(0.25, abs=0.02)
    with pytest.raises(ValueError, match="same"):
        paired_saving([1.0], [1.0, 2.0])


def test_schedule_labels():
    assert schedule_label({"name": "periodic", "period": 3}) == "periodic k=3"
    assert schedule_label({"name": "periodic", "period": 1}) == "every step"
    assert schedule_label({"name": "predictive", "min_skips": 0, "max_skips": 2, "margin": -0.1}) is None
    assert schedule_label({"name": "oracle", "min_skips": 0, "max_skips": 4, "margin": -0.1}) == "oracle, skips 0-4"
    assert schedule_label({"name": "last-value", "min_skips": 0, "max_skips": 2, "margin": 0.0}) == (
        "last-value, margin 0"
    )


def _runs(seeds, time, energy_mj, done=True):
    return [
        {"seed": s, "completion_time_s": (t if done else None), "uplink_energy_J": 1e-3 * e, "uplink_rounds": 500}
        for s, t, e in zip(seeds, time, energy_mj)
    ]


def test_schedule_study_marks_the_goal_from_the_intervals():
    seeds = list(range(1000, 1008))
    jitter = np.linspace(-0.2, 0.2, 8)

    def key(controller, sched):
        wjepa = sched is None or sched.startswith("skips")
        return ("E1", None, controller, "csi" if wjepa else None, 0, sched, "nr")

    groups = {
        key("always", None): _runs(seeds, 52 + jitter, 6.0 + jitter),
        key("proposed", "periodic k=2"): _runs(seeds, 52.5 + jitter, 3.0 + jitter),
        key("proposed", "periodic k=3"): _runs(seeds, 52.8 + jitter, 2.0 + jitter),  # best within 2 %
        key("proposed", "periodic k=4"): _runs(seeds, 56.0 + jitter, 1.5 + jitter),  # too slow
        key("proposed", None): _runs(seeds, 52.9 + jitter, 1.4 + 0.5 * jitter),  # 30 % saved: held
        key("proposed", "last-value"): _runs(seeds, 52.8 + jitter, 1.9 + jitter),  # 5 %: refuted
        key("proposed", "oracle"): _runs(seeds, 56.0 + jitter, 1.0 + jitter),  # too slow: refuted
        key("proposed", "linear-ar"): _runs(seeds, 52.8 + jitter, 1.5 + 2 * jitter),  # 25 % +- wide
        ("E1", None, "pid", None, 0, None, "nr"): _runs(seeds, 80 + jitter, 9.0 + jitter),  # not a schedule
    }
    rows = {r["schedule"]: r for r in schedule_rows(groups)}
    assert list(rows)[:4] == ["always", "periodic k=2", "periodic k=3", "periodic k=4"]
    assert rows["periodic k=4"]["within_time"] is False and rows["periodic k=3"]["within_time"] is True
    assert all(r["best_periodic"] == "periodic k=3" for r in rows.values())
    pred = rows["predictive (csi)"]
    assert pred["saving_vs_periodic"] == pytest.approx(0.3) and pred["goal"] == "held"
    assert pred["saving_lo"] >= GOAL_SAVING
    # the cheapest period completing every lap, however slow: k = 4 here
    assert pred["cheapest_periodic"] == "periodic k=4" and pred["saving_vs_cheapest"] == pytest.approx(1 - 1.4 / 1.5)
    assert rows["last-value"]["goal"] == "refuted" and rows["oracle"]["goal"] == "refuted"
    assert rows["linear-ar"]["saving_lo"] < GOAL_SAVING < rows["linear-ar"]["saving_hi"]
    assert rows["linear-ar"]["goal"] == "inconclusive"
    assert rows["always"]["goal"] is None and "pid" not in rows
    # a schedule that misses a lap is not within time
    groups[key("proposed", "periodic k=3")][0]["completion_time_s"] = None
    rows = {r["schedule"]: r for r in schedule_rows(groups)}
    assert rows["periodic k=3"]["within_time"] is False and rows["predictive (csi)"]["best_periodic"] == "periodic k=2"
    assert rows["predictive (csi)"]["saving_vs_last_value"] == pytest.approx(1 - 1.4 / 1.9)
    assert rows["last-value"]["saving_vs_last_value"] is None
    # no skipping period within time: always-transmit (k = 1) is the curve's best point
    for k in (2, 4):
        groups[key("proposed", f"periodic k={k}")] = _runs(seeds, 60 + jitter, 1.0 + jitter)
    rows = {r["schedule"]: r for r in schedule_rows(groups)}
    assert rows["predictive (csi)"]["best_periodic"] == "always"
    assert rows["predictive (csi)"]["saving_vs_periodic"] == pytest.approx(1 - 1.4 / 6.0)
    assert rows["predictive (csi)"]["saving_vs_cheapest"] == pytest.approx(1 - 1.4 / 1.0)  # slower but cheaper
    # W-JEPA's rule with other skips keeps its name, and meets its own last-value variant
    groups[key("proposed", "skips 0-4")] = _runs(seeds, 52.9 + jitter, 1.0 + 0.1 * jitter)
    groups[key("proposed", "last-value, skips 0-4")] = _runs(seeds, 52.9 + jitter, 2.0 + 0.1 * jitter)
    rows = {r["schedule"]: r for r in schedule_rows(groups)}
    assert rows["predictive (csi), skips 0-4"]["saving_vs_last_value"] == pytest.approx(0.5)
    groups[key("proposed", "oracle, skips 0-4, renewal")] = _runs(seeds, 52.9 + jitter, 1.5 + 0.1 * jitter)
    rows = {r["schedule"]: r for r in schedule_rows(groups)}
    assert rows["oracle, skips 0-4, renewal"]["saving_vs_last_value"] == pytest.approx(0.25)


def test_scheduler_option_needs_the_proposed_controller(tmp_path):
    res = CliRunner().invoke(
        main, ["closed-loop", "--controller", "pid", "--scheduler", "periodic", "-o", str(tmp_path / "r")]
    )
    assert res.exit_code == 2 and "--scheduler periodic needs --controller proposed" in res.output
    assert not (tmp_path / "r").exists()
    for args, message in (
        (["--period", "5"], "--period is for --scheduler periodic, got --scheduler predictive"),
        (["--scheduler", "periodic", "--period", "100", "--max-steps", "50"], "--period: expected at most"),
    ):
        res = CliRunner().invoke(main, ["closed-loop", *args, "-o", str(tmp_path / "r")])
        assert res.exit_code == 2 and message in res.output, res.output
        assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_future_target_powers_are_the_powers_the_robot_then_meets(cache):
    """The oracle's lookahead equals the target powers of actually running those actions,
    and leaves the env exactly where it was."""
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv

    env = RoadLoopEnv("E1", grid=GridConfig(spacing=0.4))
    env.defer_camera = True
    env.reset(seed=4)
    for _ in range(20):
        env.step(3)
    actions = [3, 1, 3, 2, 0]
    pose = env.world.pose()
    ahead = env.future_target_powers(actions)
    np.testing.assert_array_equal(env.world.pose(), pose)
    met = [env.step(a)[4]["target_power"] for a in actions]
    env.close()
    np.testing.assert_allclose(ahead, met, rtol=1e-9)
    assert len(set(np.round(ahead, 12))) > 1


@pytest.mark.slow
def test_schedule_grid_runs_and_reports(cache, tmp_path):
    """The study's grid in small: two cells per schedule family on a coarse atlas, swept
    and reported with the fixed-period table."""
    grid = tmp_path / "grid.toml"
    grid.write_text(
        'kind = "closed-loop"\n'
        '[fixed]\nscenario = "E1"\nmax_steps = 30\nspacing = 0.4\noverlap = false\n'
        '[[blocks]]\nname = "always_s{seed}"\naxes = { controller = ["always"], seed = [1000, 1001] }\n'
        '[[blocks]]\nname = "periodic{period}_s{seed}"\n'
        'axes = { scheduler = ["periodic"], period = [2], seed = [1000, 1001] }\n'
        '[[blocks]]\nname = "{scheduler}_s{seed}"\n'
        'axes = { scheduler = ["oracle", "linear-ar"], seed = [1000, 1001] }\n'
    )
    res = CliRunner().invoke(main, ["sweep", str(grid), "-o", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    m = json.loads((tmp_path / "runs" / "periodic2_s1000" / "metrics.json").read_text())
    assert m["scheduler"] == "periodic" and m["period"] == 2 and m["uplink_rounds"] == 15
    o = json.loads((tmp_path / "runs" / "oracle_s1001" / "metrics.json").read_text())
    assert o["scheduler"] == "oracle" and o["repr"] is None and 10 <= o["uplink_rounds"] < 30
    res = CliRunner().invoke(main, ["report", str(tmp_path / "runs"), "-o", str(tmp_path / "rep")])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "Uplink schedules against the fixed-period curve" in md and "| periodic k=2 | 2 |" in md
    rows = json.loads((tmp_path / "rep" / "schedules.json").read_text())["rows"]
    assert {r["schedule"] for r in rows} == {"always", "periodic k=2", "oracle", "linear-ar"}
    assert (tmp_path / "rep" / "schedules.png").stat().st_size > 1000


def test_pid_cruise_speed_is_bounded_and_labelled():
    from rfwm.experiments.closed_loop import ClosedLoopSpec
    from rfwm.experiments.report import _group_key

    with pytest.raises(InputError, match="--pid-cruise must be <= 0.5"):
        ClosedLoopSpec(controller="pid", pid_cruise=0.7).validate()
    m = {"scenario": "E1", "controller": "pid", "losses": 0, "link": "nr"}
    assert _group_key(m, {"spec": {"pid_cruise": 0.33}})[5] == "cruise 0.33 m/s"
    assert _group_key(m, {"spec": {"pid_cruise": ClosedLoopSpec().pid_cruise}})[5] is None


def test_renewal_rule_prices_an_early_uplink():
    """With max_skips 2 and a steady 3 W, waiting costs 1 W per step: an uplink one step
    early must be more than 1 W cheaper than the slot it replaces, two steps early 2 W."""
    from rfwm.link.scheduling import PredictiveScheduler, SchedulerConfig

    s = PredictiveScheduler(SchedulerConfig(max_skips=2, rule="renewal", uncertainty_threshold=None))
    s.reset()
    assert s.decide(3.0, np.array([3.0, 3.0])) == (True, "max_skips")  # first step; mean 3 W
    s.record(True)
    assert s.decide(3.0, np.array([3.5, 3.5]))[0] is False  # 0.5 W cheaper: not worth an extra uplink
    s.record(False)
    assert s.decide(3.0, np.array([4.1]))[0] is True  # > 1 W cheaper than the slot rule 1 forces
    margin = PredictiveScheduler(SchedulerConfig(max_skips=2, uncertainty_threshold=None))
    margin.record(True)
    assert margin.decide(3.0, np.array([3.5, 3.5]))[0] is True  # the margin rule spends it
    with pytest.raises(InputError, match="rule"):
        SchedulerConfig(rule="greedy").validate()


def test_paper_claims_are_marked_from_the_intervals():
    from rfwm.experiments.paper_claims import claim_rows, claims_markdown

    seeds = list(range(1000, 1008))
    j = np.linspace(-0.2, 0.2, 8)

    def runs(time, reward, energy_mj, latency):
        return [
            {
                "seed": s,
                "completion_time_s": t,
                "total_reward": r,
                "uplink_energy_J": 1e-3 * e,
                "uplink_latency_ms": lat,
            }
            for s, t, r, e, lat in zip(seeds, time, reward, energy_mj, latency)
        ]

    groups = {
        ("E1", None, "proposed", "csi", 0, None, "nr"): runs(53 + j, 830 + j, 2.7 + j, 0.5 + 0 * j),
        ("E1", None, "dqn", None, 0, None, "nr"): runs(53.1 + j, 820 + j, 140 + j, 1.5 + 0 * j),
        ("E1", None, "pid", None, 0, None, "nr"): runs(55.7 + j, 840 + j, 200 + j, 1.5 + 0 * j),
        ("E1", None, "proposed", None, 0, "last-value", "nr"): runs(40 + j, 900 + j, 1 + j, 0.1 + 0 * j),  # ignored
    }
    marks = {r["metric"]: r["mark"] for r in claim_rows(groups)}
    assert marks == {
        "completion_time_s": "inconclusive",  # overlaps the DQN's
        "total_reward": "refuted",  # the PID's is higher
        "uplink_energy_J": "held",
        "uplink_latency_ms": "held",
    }
    assert "| E1: the proposed controller spends the least uplink energy | 4.74 / 9.21 / 11.19 |" in "\n".join(
        claims_markdown(claim_rows(groups))
    )
    # E3: every controller completes every lap; the paper's claimed difference does not exist
    for c, repr_ in (("proposed", "csi"), ("dqn", None), ("pid", None)):
        groups[("E3", None, c, repr_, 0, None, "nr")] = [
            m | {"lap_completion": 1.0} for m in runs(53 + j, 830 + j, 2.7 + j, 0.5 + 0 * j)
        ]
    e3 = {r["metric"]: r for r in claim_rows(groups) if r["scenario"] == "E3"}
    assert e3["lap_completion"]["mark"] == "refuted" and e3["lap_completion"]["paper"]["dqn"] == 56.48
    assert e3["uplink_energy_J"]["mark"] == "inconclusive"  # identical runs overlap
    md = "\n".join(claims_markdown(claim_rows(groups)))
    assert "| E3 (handover): the proposed controller completes more of the lap | 100 / 56.48 / 58.99 |" in md
    assert "| E3 (handover): the proposed controller spends the least uplink energy | — |" in md
    del groups[("E1", None, "pid", None, 0, None, "nr")]
    assert {r["scenario"] for r in claim_rows(groups)} == {"E3"}
    del groups[("E3", None, "pid", None, 0, None, "nr")]
    assert claim_rows(groups) == []
