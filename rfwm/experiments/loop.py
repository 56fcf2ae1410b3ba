"""The synchronized closed loop: PyBullet robot + Sionna RT channel (atlas) + remote
controller (C-JEPA, W-JEPA, scheduler) + uplink/downlink link model.

Per 35 ms step t:
 1. the robot is at pose_t with camera image o_t; the channel g_t comes from the atlas, the
    serving AP from the scenario, p_t is the power the channel needs;
 2. the controller learns g_t from the uplink sounding, updates W-JEPA's representation
    q_t, forecasts p_hat_{t+1..t+H|t} (conditioned on its own C-JEPA imagination) and the
    scheduler decides rho_t;
 3. if rho_t = 1 the robot transmits its payload at p_t (energy, latency from
    :mod:`rfwm.link.model`); a transmission is delivered unless it misses the 35 ms deadline or
    is one of the forced losses (E6);
 4. the controller folds in the delivered observation (posterior) or imagines (prior),
    picks a_t and sends it on the downlink; the robot executes it for one step. During a
    handover interruption the robot runs the action plan the last downlink carried (the
    proposed controller's imagined next actions) or repeats the last action (baselines).

The controllers are in :mod:`rfwm.experiments.controllers`; one run with its files is
:func:`rfwm.experiments.closed_loop.run_closed_loop`.

Example::

    out = simulate(env, controller, seed=0, max_steps=300)
    out["metrics"]["uplink_rounds"], out["trace"]["p"].shape     # (T,)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.link.model import PAYLOAD_BITS, LinkConfig, downlink_latency_s, uplink


@dataclass(frozen=True)
class LossSchedule:
    """E6: the ``count`` consecutive uplink attempts from step ``start`` on are lost."""

    start: int = 0
    count: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


TRACE_KEYS = (
    "time_s",
    "x",
    "y",
    "yaw",
    "rho",
    "delivered",
    "p",
    "p_hat_1",
    "p_hat_H",
    "reward",
    "action",
    "serving_ap",
    "energy_J",
    "uplink_latency_ms",
    "downlink_latency_ms",
    "lap_completion",
    "delta",
    "detector_stat",
    "occlusion",
    "detected",
    "adapting",
)


def simulate(
    env,
    controller,
    seed: int,
    max_steps: int | None = None,
    losses: LossSchedule = LossSchedule(),
    link: LinkConfig = LinkConfig(),
    on_step: Callable[[int], None] | None = None,
) -> dict:
    """One run; returns ``{"metrics": {...}, "trace": {key: (T,) array}, "p_hat": (T, H),
    "reasons": [str]}``."""
    deferred = env.defer_camera
    env.defer_camera = True
    try:
        return _run(env, controller, seed, max_steps, losses, link, on_step)
    finally:
        env.defer_camera = deferred
        finish = getattr(controller, "finish", None)
        if finish is not None:
            finish()


@dataclass
class _Tally:
    """The running totals of one run."""

    attempts: int = 0  # uplink attempts since the forced losses' start
    energy: float = 0.0  # uplink energy [J]
    rounds: int = 0
    handovers: int = 0
    ul_lat: list = field(default_factory=list)  # [s]
    dl_lat: list = field(default_factory=list)  # [s]
    total_reward: float = 0.0
    completion_time: float | None = None
    reason_end: str = "max_steps"


def _uplink(t, rho, csi_s, gains_s, p_now, bits, env, link, losses, outage, tally) -> tuple[bool, float, float]:
    """The step's uplink (if rho): (delivered, energy [J], latency [ms])."""
    ok, e_t, lat_ms = False, 0.0, np.nan
    if rho:
        tx = uplink(csi_s, bits, env.power_cfg, link, power_w=p_now, gains=gains_s)
        lost = losses.count > 0 and t >= losses.start and tally.attempts < losses.count
        if t >= losses.start:
            tally.attempts += 1
        ok = tx.delivered and not lost and not outage
        e_t, lat_ms = tx.energy_j, 1e3 * tx.latency_s
        tally.energy += e_t
        tally.rounds += 1
        tally.ul_lat.append(tx.latency_s)
    return ok, e_t, lat_ms


def _run(env, controller, seed, max_steps, losses, link, on_step) -> dict:
    obs, info = env.reset(seed=seed)
    controller.reset()
    bits = PAYLOAD_BITS[controller.payload]
    H = max(controller.horizon, 1)
    rows = {k: [] for k in TRACE_KEYS}
    preds, reasons = [], []
    tally = _Tally()
    outage_steps = int(np.ceil(link.handover_interruption_s / CONTROL_STEP_S - 1e-9))
    outage_until = -1
    prev_serving = int(info["serving_ap"])
    robot_action = None  # what the robot executes (last delivered downlink)
    plan: list = []  # actions the downlink carried for an outage
    handovers_possible = getattr(env.serving, "policy", "fixed") != "fixed"
    for t in range(max_steps or env.max_steps):
        serving = int(info["serving_ap"])
        if serving != prev_serving:
            tally.handovers += 1
            outage_until = t + outage_steps
        prev_serving = serving
        outage = t < outage_until
        csi_s = info["csi"][serving]
        gains_all = info.get("mrc_gains")  # RoadLoopEnv's; another env: computed from the CSI
        gains_s = None if gains_all is None else gains_all[serving]
        p_now = float(info["target_power"])
        rho, reason, p_hat = controller.plan(info["csi"], p_now)
        ok, e_t, lat_ms = _uplink(t, rho, csi_s, gains_s, p_now, bits, env, link, losses, outage, tally)
        controller.delivered(ok)
        if ok or controller.needs_camera:  # the camera frame is rendered only when used
            obs, info["camera"] = env.camera_observation()
        action = controller.act(obs if ok else None, info)
        if not outage or robot_action is None:
            robot_action = action
            plan = controller.action_plan(outage_steps) if handovers_possible else []
        elif plan:
            robot_action = plan.pop(0)  # the proposed controller's imagined plan
        controller.executed(robot_action)
        env.holding = controller.holding
        delta, stat, occlusion, detected, adapting, extra_bits = controller.resilience_trace()
        if extra_bits:  # the detector's one-off upload of the last K frames
            tx = uplink(csi_s, extra_bits, env.power_cfg, link, power_w=p_now, gains=gains_s)
            e_t += tx.energy_j
            tally.energy += tx.energy_j
        dl = downlink_latency_s(csi_s, env.power_cfg, link, gains_s)
        tally.dl_lat.append(dl)
        p_hat_1 = preds[-1][0] if preds else np.nan  # made at t-1 for t
        h_pred = preds[-H][H - 1] if len(preds) >= H else np.nan  # made at t-H for t
        for k, v in (
            ("time_s", info["time_s"]),
            ("x", info["pose"][0]),
            ("y", info["pose"][1]),
            ("yaw", info["pose"][2]),
            ("rho", int(rho)),
            ("delivered", int(ok)),
            ("p", p_now),
            ("p_hat_1", p_hat_1),
            ("p_hat_H", h_pred),
            ("serving_ap", serving),
            ("energy_J", e_t),
            ("uplink_latency_ms", lat_ms),
            ("downlink_latency_ms", 1e3 * dl),
            ("delta", delta),
            ("detector_stat", stat),
            ("occlusion", occlusion),
            ("detected", detected),
            ("adapting", adapting),
        ):
            rows[k].append(v)
        obs, r, terminated, truncated, info = env.step(robot_action)
        done = _after_step(t, r, terminated or truncated, info, robot_action, env.laps, rows, tally)
        preds.append(p_hat)
        reasons.append(reason)
        if on_step is not None:
            on_step(t)
        if done:
            break
    trace = {k: np.asarray(v, dtype=np.float64) for k, v in rows.items()}
    return {
        "metrics": _metrics(trace, tally, info, env.laps, bits),
        "trace": trace,
        "p_hat": np.asarray(preds),
        "reasons": reasons,
    }


def _after_step(t, r, done, info, robot_action, laps, rows, tally) -> bool:
    """Record the step's outcome (reward, action, lap completion); True when the run ends."""
    tally.total_reward += float(r)
    rows["reward"].append(float(r))
    rows["action"].append(float(np.asarray(robot_action, dtype=np.float64).ravel()[0]))
    rows["lap_completion"].append(float(info["lap_completion"]))
    if info["lap_completion"] >= laps and tally.completion_time is None:
        tally.completion_time = (t + 1) * CONTROL_STEP_S
    if done:
        tally.reason_end = info.get("termination", "max_steps")
    return done


def _metrics(trace: dict, tally: _Tally, info: dict, laps: int, bits: int) -> dict:
    return {
        "completion_time_s": tally.completion_time,
        "total_reward": tally.total_reward,
        "uplink_rounds": tally.rounds,
        "uplink_energy_J": tally.energy,
        "uplink_latency_ms": 1e3 * float(np.mean(tally.ul_lat)) if tally.ul_lat else None,
        "downlink_latency_ms": 1e3 * float(np.mean(tally.dl_lat)) if tally.dl_lat else None,
        "lap_completion": float(min(info["lap_completion"] / laps, 1.0)),
        "steps": len(trace["reward"]),
        "delivered_rounds": int(trace["delivered"].sum()),
        "handovers": tally.handovers,
        "termination": str(tally.reason_end),
        "payload_bits": bits,
    }


def power_prediction_error(trace: dict) -> float | None:
    """Mean |p_hat_{t|t-1} - p_t| over the run (W), None without predictions."""
    m = np.isfinite(trace["p_hat_1"])
    return float(np.mean(np.abs(trace["p_hat_1"][m] - trace["p"][m]))) if m.any() else None
