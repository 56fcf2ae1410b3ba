"""The synchronized closed loop: PyBullet robot + Sionna RT channel (atlas) + remote
controller (C-JEPA, W-JEPA, scheduler) + uplink/downlink link model (:mod:`rfwm.link.registry`:
the 5G NR link layer by default, or the ideal link).

Per 35 ms step t:
 1. the robot is at pose_t with camera image o_t; the channel g_t comes from the atlas, the
    serving AP from the scenario, p_t is the power the channel needs;
 2. the controller learns g_t from the uplink sounding, updates W-JEPA's representation
    q_t, forecasts p_hat_{t+1..t+H|t} (conditioned on its own C-JEPA imagination) and the
    scheduler decides rho_t;
 3. if rho_t = 1 the robot transmits its payload at p_t over the link model (MCS, slots,
    HARQ, energy, latency); a packet is delivered unless the link loses it (transport-block
    errors beyond HARQ, the 35 ms deadline), a handover interrupts the link, or it is one of
    the forced losses (E6);
 4. the controller folds in the delivered observation (posterior) or imagines (prior),
    picks a_t and sends it on the downlink. When the downlink packet is lost (or during a
    handover interruption) the robot runs the action plan the last delivered downlink
    carried (the proposed controller's imagined next actions) or repeats the last action.

The controllers are in :mod:`rfwm.experiments.controllers`; one run with its files is
:func:`rfwm.experiments.closed_loop.run_closed_loop`.

Example::

    out = simulate(env, controller, seed=0, max_steps=300)      # on the NR link
    out["metrics"]["uplink_packets_lost"], out["trace"]["ul_mcs"].shape     # (T,)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.link.model import DOWNLINK_BITS, PAYLOAD_BITS, Transmission
from rfwm.link.power import mrc_gains
from rfwm.link.registry import make_link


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
    "ul_mcs",
    "ul_bler",
    "ul_harq_retx",
    "ul_lost",
    "dl_delivered",
    "dl_mcs",
    "dl_bler",
    "dl_harq_retx",
    "outage",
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
    link=None,
    on_step: Callable[[int], None] | None = None,
) -> dict:
    """One run; returns ``{"metrics": {...}, "trace": {key: (T,) array}, "p_hat": (T, H),
    "reasons": [str]}``. ``link``: a link model of :mod:`rfwm.link.registry` (None: the NR
    link for ``env``); it is reset with ``seed``."""
    deferred = env.defer_camera
    env.defer_camera = True
    link = make_link("nr", env) if link is None else link
    link.reset(seed)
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
    ul_lat: list = field(default_factory=list)  # [s], delivered uplink packets
    dl_lat: list = field(default_factory=list)  # [s], delivered downlink packets
    ul: list = field(default_factory=list)  # every uplink Transmission
    dl: list = field(default_factory=list)  # every downlink Transmission
    ul_lost: int = 0
    dl_lost: int = 0
    total_reward: float = 0.0
    completion_time: float | None = None
    reason_end: str = "max_steps"


def _uplink(t, rho, gains_s, p_now, bits, link, losses, outage, tally) -> tuple[bool, Transmission | None]:
    """The step's uplink packet (if rho): (delivered, the link's outcome)."""
    if not rho:
        return False, None
    tx = link.uplink(gains_s, p_now, bits)
    lost = losses.count > 0 and t >= losses.start and tally.attempts < losses.count
    if t >= losses.start:
        tally.attempts += 1
    ok = tx.delivered and not lost and not outage
    tally.energy += tx.energy_j
    tally.rounds += 1
    tally.ul.append(tx)
    if ok:
        tally.ul_lat.append(tx.latency_s)
    else:
        tally.ul_lost += 1
    return ok, tx


def _downlink(gains_s, link, outage, tally) -> tuple[bool, Transmission | None]:
    """The step's action packet: (delivered, the link's outcome; None during an outage)."""
    if outage:
        tally.dl_lost += 1
        return False, None
    tx = link.downlink(gains_s, DOWNLINK_BITS)
    tally.dl.append(tx)
    if tx.delivered:
        tally.dl_lat.append(tx.latency_s)
    else:
        tally.dl_lost += 1
    return tx.delivered, tx


def _link_columns(ul: Transmission | None, ul_ok: bool, dl: Transmission | None, dl_ok: bool) -> tuple:
    """The step's link columns of the trace (NaN where no packet was sent)."""
    nan = np.nan
    ul_cols = (nan, nan, nan, 0) if ul is None else (ul.mcs, ul.bler, ul.retx, int(not ul_ok))
    dl_cols = (nan, nan, nan) if dl is None else (dl.mcs, dl.bler, dl.retx)
    ul_lat = 1e3 * ul.latency_s if ul is not None and ul_ok else nan
    dl_lat = 1e3 * dl.latency_s if dl is not None and dl_ok else nan
    return ul_lat, dl_lat, ul_cols, (int(dl_ok),) + dl_cols


def _run(env, controller, seed, max_steps, losses, link, on_step) -> dict:
    obs, info = env.reset(seed=seed)
    controller.reset()
    bits = PAYLOAD_BITS[controller.payload]
    H = max(controller.horizon, 1)
    rows = {k: [] for k in TRACE_KEYS}
    preds, reasons = [], []
    tally = _Tally()
    outage_steps = link.handover.interruption_steps
    outage_until = -1
    prev_serving = int(info["serving_ap"])
    robot_action = None  # what the robot executes (last delivered downlink)
    plan: list = []  # the imagined actions the last delivered downlink carried
    # the plan is imagined only where handovers happen (a lost downlink elsewhere is a rare
    # deep fade: the robot repeats the last action)
    handovers_possible = getattr(env.serving, "policy", "fixed") != "fixed"
    for t in range(max_steps or env.max_steps):
        serving = int(info["serving_ap"])
        if serving != prev_serving:
            tally.handovers += 1
            outage_until = t + outage_steps
        prev_serving = serving
        outage = t < outage_until
        gains_all = info.get("mrc_gains")  # RoadLoopEnv's; another env: computed from the CSI
        gains_s = mrc_gains(info["csi"][serving]) if gains_all is None else gains_all[serving]
        p_now = float(info["target_power"])
        rho, reason, p_hat = controller.plan(info["csi"], p_now)
        ok, ul = _uplink(t, rho, gains_s, p_now, bits, link, losses, outage, tally)
        controller.delivered(ok)
        if ok or controller.needs_camera:  # the camera frame is rendered only when used
            obs, info["camera"] = env.camera_observation()
        action = controller.act(obs if ok else None, info)
        dl_ok, dl = _downlink(gains_s, link, outage, tally)
        if dl_ok or robot_action is None:
            robot_action = action
            plan = controller.action_plan(outage_steps) if handovers_possible else []
        elif plan:
            robot_action = plan.pop(0)  # the proposed controller's imagined plan
        controller.executed(robot_action)
        env.holding = controller.holding
        delta, stat, occlusion, detected, adapting, extra_bits = controller.resilience_trace()
        e_t = 0.0 if ul is None else ul.energy_j
        if extra_bits:  # the detector's one-off upload of the last K frames
            tx = link.uplink(gains_s, p_now, extra_bits)
            e_t += tx.energy_j
            tally.energy += tx.energy_j
        ul_lat, dl_lat, ul_cols, dl_cols = _link_columns(ul, ok, dl, dl_ok)
        p_hat_1 = preds[-1][0] if preds else np.nan  # made at t-1 for t
        h_pred = preds[-H][H - 1] if len(preds) >= H else np.nan  # made at t-H for t
        for k, v in zip(
            (
                "time_s", "x", "y", "yaw", "rho", "delivered", "p", "p_hat_1", "p_hat_H", "serving_ap",
                "energy_J", "uplink_latency_ms", "downlink_latency_ms", "ul_mcs", "ul_bler", "ul_harq_retx",
                "ul_lost", "dl_delivered", "dl_mcs", "dl_bler", "dl_harq_retx", "outage",
                "delta", "detector_stat", "occlusion", "detected", "adapting",
            ),
            (
                info["time_s"], info["pose"][0], info["pose"][1], info["pose"][2], int(rho), int(ok), p_now,
                p_hat_1, h_pred, serving, e_t, ul_lat, dl_lat, *ul_cols, *dl_cols, int(outage),
                delta, stat, occlusion, detected, adapting,
            ),
        ):  # fmt: skip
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
        "metrics": _metrics(trace, tally, info, env.laps, bits, link.name),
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
    if info["lap_completion"] >= 1.0 and tally.completion_time is None:  # the env's fraction of all laps
        tally.completion_time = (t + 1) * CONTROL_STEP_S
    if done:
        tally.reason_end = info.get("termination", "max_steps")
    return done


def _metrics(trace: dict, tally: _Tally, info: dict, laps: int, bits: int, link_name: str) -> dict:
    return {
        "completion_time_s": tally.completion_time,
        "total_reward": tally.total_reward,
        "uplink_rounds": tally.rounds,
        "uplink_energy_J": tally.energy,
        "uplink_latency_ms": _mean_ms(tally.ul_lat),
        "downlink_latency_ms": _mean_ms(tally.dl_lat),
        "lap_completion": float(min(info["lap_completion"], 1.0)),
        "steps": len(trace["reward"]),
        "delivered_rounds": int(trace["delivered"].sum()),
        "handovers": tally.handovers,
        "termination": str(tally.reason_end),
        "payload_bits": bits,
        "link": link_name,
        **_direction_metrics("uplink", tally.ul, tally.ul_lat, tally.ul_lost),
        **_direction_metrics("downlink", tally.dl, tally.dl_lat, tally.dl_lost),
    }


def _mean_ms(latencies: list) -> float | None:
    return 1e3 * float(np.mean(latencies)) if latencies else None


def _direction_metrics(name: str, sent: list, latencies: list, lost: int) -> dict:
    """Packets delivered / lost, TB error rate (failed / all TB transmissions), mean MCS, HARQ
    retransmissions and latency percentiles of one direction."""
    tb_tx = sum(tx.tb_tx for tx in sent)
    mcs = [tx.mcs for tx in sent if tx.mcs >= 0]
    lat = np.asarray(latencies) * 1e3
    return {
        f"{name}_packets_delivered": len(latencies),
        f"{name}_packets_lost": int(lost),
        f"{name}_bler": sum(tx.tb_errors for tx in sent) / tb_tx if tb_tx else None,
        f"{name}_mean_mcs": float(np.mean(mcs)) if mcs else None,
        f"{name}_harq_retx": int(sum(tx.retx for tx in sent)),
        f"{name}_latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else None,
        f"{name}_latency_p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
    }


def power_prediction_error(trace: dict) -> float | None:
    """Mean |p_hat_{t|t-1} - p_t| over the run (W), None without predictions."""
    m = np.isfinite(trace["p_hat_1"])
    return float(np.mean(np.abs(trace["p_hat_1"][m] - trace["p"][m]))) if m.any() else None
