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
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from rfwm.baselines.pid import PIDLaneFollower
from rfwm.infra.cpus import usable_cpus
from rfwm.infra.errors import InputError
from rfwm.link.model import PAYLOAD_BITS, LinkConfig, downlink_latency_s, uplink
from rfwm.link.scheduling import AlwaysTransmit

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.sim_bridge.robot.perturbations import VisualPerturbation

BRAKE_ACTION = 4

CONTROLLERS = ("proposed", "always", "dqn", "pid", "vit")
LOOP_SCENARIOS = ("E1", "E2", "E3", "E4", "E5", "E6", "E7", "E8")


def env_scenario(scenario: str) -> str:
    """E5 (representations in the loop), E6 (forced losses), E7 (illumination) and E8 (mud)
    run on E1's world and radio."""
    key = scenario.strip().upper()
    if key not in LOOP_SCENARIOS:
        raise InputError(f"unknown closed-loop scenario {scenario!r}; valid: {', '.join(LOOP_SCENARIOS)}")
    return "E1" if key in ("E5", "E6", "E7", "E8") else key


def visual_perturbation(scenario: str, onset: int) -> VisualPerturbation:
    """E7: the dusk light from step ``onset``; E8: mud on the lens from ``onset``; else none."""
    key = scenario.strip().upper()
    kind = {"E7": "illumination", "E8": "mud"}.get(key, "none")
    return VisualPerturbation(kind, onset if kind != "none" else 0)


@dataclass(frozen=True)
class LossSchedule:
    """E6: the ``count`` consecutive uplink attempts from step ``start`` on are lost."""
    start: int = 0
    count: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


class LatentController:
    """The proposed controller (C-JEPA + W-JEPA + predictive scheduler), or with
    ``scheduler=AlwaysTransmit()`` and no W-JEPA the always-transmit reference. Payload:
    C-JEPA's image embedding x_t (the robot runs the encoder).

    ``overlap``: as soon as the robot has its action (:meth:`executed`), the imagination
    of the next step's forecast starts on a second thread
    (:meth:`rfwm.cjepa.agent.CJEPAAgent.prefetch_imagination`) and runs while the
    robot's physics step does, as it would on the controller's own machine; :meth:`plan`
    takes it. Bit-identical to ``overlap=False``. :meth:`finish` stops the thread. On a
    machine (or CPU set) with a single CPU ``overlap`` is off: the threads would only take
    turns.
    """

    payload = "latent"

    @property
    def needs_camera(self) -> bool:
        """The robot-side resilience pipeline looks at every frame, sent or not."""
        return self.resilience is not None

    def __init__(self, cjepa, wjepa=None, scheduler=None, csi_shape: tuple[int, int, int] = (3, 8, 16),
                 overlap: bool = True):
        from rfwm.cjepa.agent import CJEPAAgent
        self.agent = CJEPAAgent(cjepa)
        self.overlap = bool(overlap) and usable_cpus() >= 2
        self.wjepa = wjepa
        self.scheduler = scheduler if scheduler is not None else AlwaysTransmit()
        self.rep = None
        if wjepa is not None:
            from rfwm.wjepa.features import OnlineRepresentation
            self.rep = OnlineRepresentation(wjepa.repr_cfg, csi_shape)
        self.horizon = wjepa.horizon if wjepa is not None else 0
        self.resilience = None

    def attach_resilience(self, make) -> None:
        """``make(agent)`` -> :class:`rfwm.resilience.mechanism.AdaptiveResilience`: the
        robot then encodes its camera through that pipeline and the detector runs."""
        self.resilience = make(self.agent)

    def finish(self) -> None:
        """Stop the background imagination thread (a later run starts a new one)."""
        self.agent.close_background()

    def reset(self) -> None:
        self.agent.reset()
        self.scheduler.reset()
        if self.rep is not None:
            self.rep.reset()
        if self.resilience is not None:
            self.resilience.reset()
        self._t = 0
        self._observed = False
        self.holding = False

    def plan(self, csi: np.ndarray, p_now: float) -> tuple[bool, str, np.ndarray]:
        p_hat = np.full(max(self.horizon, 1), np.nan)
        uncertainty = 0.0
        if self.wjepa is not None:
            from rfwm.wjepa.model_io import predict_step
            q = self.rep.push(csi)
            h, z, _ = self.agent.imagine_ahead(self.horizon + 1, entropy=False)
            p_hat = predict_step(self.wjepa.model, q, h[1:], z[1:])
            uncertainty = self.agent.surprise
        rho, reason = self.scheduler.decide(p_now, p_hat, uncertainty)
        return rho, reason, p_hat

    def act(self, obs: np.ndarray | None, info: dict):
        res = self.resilience
        self._observed = obs is not None
        if res is not None:
            self.holding = res.hold > 0 or res.restarting > 0
            if res.hold > 0:                      # adapting: the robot brakes, C-JEPA waits
                self._observed = False
                return BRAKE_ACTION
            seen = res.perceive(info["camera"])   # the robot's pipeline; frames kept for uploads
            obs = seen if obs is not None else None
        if obs is not None:
            self.agent.observe(obs)
        else:
            self.agent.imagine_step()
        return self.agent.act()

    def delivered(self, ok: bool) -> None:
        self.scheduler.record(ok)

    def action_plan(self, steps: int) -> list[int]:
        return self.agent.action_plan(steps)

    def executed(self, action) -> None:
        """The action the robot actually ran (from its buffered plan during a link outage):
        C-JEPA's next state is conditioned on it; with ``overlap`` the next forecast's
        imagination starts from that state in the background."""
        self.agent.set_prev_action(int(action))
        if self.resilience is not None:
            self.resilience.after_step(self.agent, self.agent.prev_action, self._observed, self._t)
        self._t += 1
        if self.overlap and self.wjepa is not None:
            self.agent.prefetch_imagination(self.horizon + 1)

    def resilience_trace(self) -> tuple[float, float, float, int, int, int]:
        """(Delta_t, detector statistic, lens occlusion share, detected, braking for an
        adaptation, one-off upload bits) of this step."""
        r = self.resilience
        if r is None:
            return float("nan"), float("nan"), float("nan"), 0, 0, 0
        return (r.last_delta, r.last_statistic, r.last_occlusion, int(r.detected), int(r.hold > 0),
                int(r.extra_uplink_bits))


class HoldingController:
    """Baselines that need a fresh image every step (DQN on the CarRacing-style image, PID
    on the camera image); without one they repeat their last command."""

    payload = "image"
    holding = False                        # never pauses the robot on purpose
    needs_camera = False                   # looks at a frame only when it is delivered

    def __init__(self, kind: str, env, dqn=None):
        self.kind, self.env = kind, env
        if kind == "dqn":
            from rfwm.baselines.dqn import DQNPolicy
            q, cfg = dqn
            self.policy = DQNPolicy(q, cfg.frames)
        else:
            self.pid = PIDLaneFollower(theta=env.theta)
        self.scheduler = AlwaysTransmit()
        self.horizon = 0

    def reset(self) -> None:
        self.last = 0 if self.kind == "dqn" else np.zeros(2, np.float32)
        if self.kind == "dqn":
            self.policy.reset()
        else:
            self.pid.reset()

    def plan(self, csi, p_now):
        return True, "always", np.full(1, np.nan)

    def act(self, obs: np.ndarray | None, info: dict):
        if obs is not None:
            self.last = self.policy.act(obs, info) if self.kind == "dqn" else self.pid.act(info["camera"]).astype(np.float32)
        return self.last

    def delivered(self, ok: bool) -> None:
        pass

    def action_plan(self, steps: int) -> list:
        return []

    def executed(self, action) -> None:
        pass

    def resilience_trace(self) -> tuple[float, float, float, int, int, int]:
        return float("nan"), float("nan"), float("nan"), 0, 0, 0


class TokenController(HoldingController):
    """The ViT-token predictive baseline (:mod:`rfwm.baselines.vit`): sends the 196 x 128 patch tokens
    every step; without a delivered frame it acts on tokens predicted from the last ones and
    the action it sent."""

    payload = "vit_tokens"

    def __init__(self, model):
        from rfwm.baselines.vit import ViTPolicy
        self.policy = ViTPolicy(model)
        self.scheduler = AlwaysTransmit()
        self.horizon = 0

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: np.ndarray | None, info: dict):
        return self.policy.step(obs)

    def executed(self, action) -> None:
        self.policy.last_action = int(action)


TRACE_KEYS = ("time_s", "x", "y", "yaw", "rho", "delivered", "p", "p_hat_1", "p_hat_H", "reward", "action",
              "serving_ap", "energy_J", "uplink_latency_ms", "downlink_latency_ms", "lap_completion",
              "delta", "detector_stat", "occlusion", "detected", "adapting")


def run_closed_loop(env, controller, seed: int, max_steps: int | None = None, losses: LossSchedule = LossSchedule(),
                    link: LinkConfig = LinkConfig(), on_step: Callable[[int], None] | None = None) -> dict:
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


def _run(env, controller, seed, max_steps, losses, link, on_step) -> dict:
    obs, info = env.reset(seed=seed)
    controller.reset()
    bits = PAYLOAD_BITS[controller.payload]
    H = max(controller.horizon, 1)
    rows = {k: [] for k in TRACE_KEYS}
    preds, reasons = [], []
    attempts = 0
    energy = 0.0
    ul_lat, dl_lat = [], []
    rounds = 0
    handovers = 0
    outage_steps = int(np.ceil(link.handover_interruption_s / CONTROL_STEP_S - 1e-9))
    outage_until = -1
    prev_serving = int(info["serving_ap"])
    robot_action = None                    # what the robot executes (last delivered downlink)
    plan: list = []                        # actions the downlink carried for an outage
    handovers_possible = getattr(env.serving, "policy", "fixed") != "fixed"
    total_reward = 0.0
    completion_time = None
    reason_end = "max_steps"
    limit = max_steps or env.max_steps
    for t in range(limit):
        serving = int(info["serving_ap"])
        if serving != prev_serving:
            handovers += 1
            outage_until = t + outage_steps
        prev_serving = serving
        outage = t < outage_until
        csi_s = info["csi"][serving]
        gains_all = info.get("mrc_gains")              # RoadLoopEnv's; another env: computed from the CSI
        gains_s = None if gains_all is None else gains_all[serving]
        p_now = float(info["target_power"])
        rho, reason, p_hat = controller.plan(info["csi"], p_now)
        ok, e_t, lat_ms = False, 0.0, np.nan
        if rho:
            tx = uplink(csi_s, bits, env.power_cfg, link, power_w=p_now, gains=gains_s)
            lost = losses.count > 0 and t >= losses.start and attempts < losses.count
            if t >= losses.start:
                attempts += 1
            ok = tx.delivered and not lost and not outage
            e_t, lat_ms = tx.energy_j, 1e3 * tx.latency_s
            energy += e_t
            rounds += 1
            ul_lat.append(tx.latency_s)
        controller.delivered(ok)
        if ok or controller.needs_camera:     # the camera frame is rendered only when used
            obs, info["camera"] = env.camera_observation()
        action = controller.act(obs if ok else None, info)
        if not outage or robot_action is None:
            robot_action = action
            plan = controller.action_plan(outage_steps) if handovers_possible else []
        elif plan:
            robot_action = plan.pop(0)        # the proposed controller's imagined plan
        controller.executed(robot_action)
        env.holding = controller.holding
        delta, stat, occlusion, detected, adapting, extra_bits = controller.resilience_trace()
        if extra_bits:                        # the detector's one-off upload of the last K frames
            tx = uplink(csi_s, extra_bits, env.power_cfg, link, power_w=p_now, gains=gains_s)
            e_t += tx.energy_j
            energy += tx.energy_j
        dl = downlink_latency_s(csi_s, env.power_cfg, link, gains_s)
        dl_lat.append(dl)
        p_hat_1 = preds[-1][0] if preds else np.nan                 # made at t-1 for t
        h_pred = preds[-H][H - 1] if len(preds) >= H else np.nan     # made at t-H for t
        for k, v in (("time_s", info["time_s"]), ("x", info["pose"][0]), ("y", info["pose"][1]), ("yaw", info["pose"][2]),
                     ("rho", int(rho)), ("delivered", int(ok)), ("p", p_now), ("p_hat_1", p_hat_1),
                     ("p_hat_H", h_pred), ("serving_ap", serving), ("energy_J", e_t),
                     ("uplink_latency_ms", lat_ms), ("downlink_latency_ms", 1e3 * dl), ("delta", delta),
                     ("detector_stat", stat), ("occlusion", occlusion), ("detected", detected),
                     ("adapting", adapting)):
            rows[k].append(v)
        obs, r, terminated, truncated, info = env.step(robot_action)
        total_reward += float(r)
        rows["reward"].append(float(r))
        rows["action"].append(float(np.asarray(robot_action, dtype=np.float64).ravel()[0]))
        rows["lap_completion"].append(float(info["lap_completion"]))
        preds.append(p_hat)
        reasons.append(reason)
        if on_step is not None:
            on_step(t)
        if info["lap_completion"] >= env.laps and completion_time is None:
            completion_time = (t + 1) * CONTROL_STEP_S
        if terminated or truncated:
            reason_end = info.get("termination", "max_steps")
            break
    trace = {k: np.asarray(v, dtype=np.float64) for k, v in rows.items()}
    metrics = {
        "completion_time_s": completion_time,
        "total_reward": total_reward,
        "uplink_rounds": rounds,
        "uplink_energy_J": energy,
        "uplink_latency_ms": 1e3 * float(np.mean(ul_lat)) if ul_lat else None,
        "downlink_latency_ms": 1e3 * float(np.mean(dl_lat)) if dl_lat else None,
        "lap_completion": float(min(info["lap_completion"] / env.laps, 1.0)),
        "steps": len(rows["reward"]),
        "delivered_rounds": int(trace["delivered"].sum()),
        "handovers": handovers,
        "termination": str(reason_end),
        "payload_bits": bits,
    }
    return {"metrics": metrics, "trace": trace, "p_hat": np.asarray(preds), "reasons": reasons}


def power_prediction_error(trace: dict) -> float | None:
    """Mean |p_hat_{t|t-1} - p_t| over the run (W), None without predictions."""
    m = np.isfinite(trace["p_hat_1"])
    return float(np.mean(np.abs(trace["p_hat_1"][m] - trace["p"][m]))) if m.any() else None
