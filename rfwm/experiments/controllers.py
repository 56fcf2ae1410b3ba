"""The remote controllers of the closed loop and the registry that builds them by name.

:data:`CONTROLLERS` maps each ``--controller`` name to a :class:`ControllerEntry`: its
builder (loads its models, the shipped ones unless the run names a file, and returns the
controller and the record of the model files used), the env action mode it drives with and
what it takes part in (C-JEPA's resilience pipeline, W-JEPA + the predictive scheduler).

Every controller offers what :func:`rfwm.experiments.loop.simulate` calls per step:
``plan(csi, p_now) -> (rho, reason, p_hat (H,))``, ``delivered(ok)``, ``act(obs | None,
info) -> action``, ``action_plan(steps)``, ``executed(action)``, ``resilience_trace()``,
``reset()``; and the attributes ``payload`` (a key of
:data:`rfwm.link.model.PAYLOAD_BITS`), ``horizon``, ``holding``, ``needs_camera``.

Example::

    entry = CONTROLLERS["pid"]
    env = RoadLoopEnv("E1", action_mode=entry.action_mode)
    controller, models = entry.build(spec, env)      # models: {} (the PID loads none)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.baselines.pid import PIDGains, PIDLaneFollower
from rfwm.infra.cpus import usable_cpus
from rfwm.infra.model_registry import shipped_model
from rfwm.link.scheduling import AlwaysTransmit

BRAKE_ACTION = 4


class LatentController:
    """The proposed controller (C-JEPA + W-JEPA + predictive scheduler), or with
    ``scheduler=AlwaysTransmit()`` and no W-JEPA the always-transmit reference. Payload:
    C-JEPA's image embedding x_t (the robot runs the encoder).

    ``forecaster`` (without ``wjepa``): one of :mod:`rfwm.link.forecasters`, which then
    gives the scheduler its p_hat in W-JEPA's place; the oracle is handed the actions
    C-JEPA imagines for this step and the next ones. A scheduler without a forecast (the
    fixed period) takes neither. C-JEPA, its imagination while skipping and the surprise
    the rule reads are the same in every case.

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

    def __init__(
        self,
        cjepa,
        wjepa=None,
        scheduler=None,
        csi_shape: tuple[int, int, int] = (3, 8, 16),
        overlap: bool = True,
        forecaster=None,
    ):
        from rfwm.cjepa.agent import CJEPAAgent

        self.agent = CJEPAAgent(cjepa)
        self.overlap = bool(overlap) and usable_cpus() >= 2
        self.wjepa = wjepa
        self.forecaster = forecaster
        self.scheduler = scheduler if scheduler is not None else AlwaysTransmit()
        self.rep = None
        if wjepa is not None:
            from rfwm.wjepa.features import OnlineRepresentation

            self.rep = OnlineRepresentation(wjepa.repr_cfg, csi_shape)
        self.horizon = wjepa.horizon if wjepa is not None else getattr(forecaster, "horizon", 0)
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
        if self.forecaster is not None:
            self.forecaster.reset()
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
        elif self.forecaster is not None:
            from rfwm.link.forecasters import OracleForecaster

            if isinstance(self.forecaster, OracleForecaster):
                # before act, the imagined actions are a_t, a_{t+1}, ..: the robot's next moves
                p_hat = self.forecaster.forecast(self.agent.action_plan(self.horizon))
            else:
                p_hat = self.forecaster.forecast(p_now)
            uncertainty = self.agent.surprise
        rho, reason = self.scheduler.decide(p_now, p_hat, uncertainty)
        return rho, reason, p_hat

    def act(self, obs: np.ndarray | None, info: dict):
        res = self.resilience
        self._observed = obs is not None
        if res is not None:
            self.holding = res.hold > 0 or res.restarting > 0
            if res.hold > 0:  # adapting: the robot brakes, C-JEPA waits
                self._observed = False
                return BRAKE_ACTION
            seen = res.perceive(info["camera"])  # the robot's pipeline; frames kept for uploads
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
        return (
            r.last_delta,
            r.last_statistic,
            r.last_occlusion,
            int(r.detected),
            int(r.hold > 0),
            int(r.extra_uplink_bits),
        )


class HoldingController:
    """Baselines that need a fresh image every step (DQN on the CarRacing-style image, PID
    on the camera image); without one they repeat their last command."""

    payload = "image"
    holding = False  # never pauses the robot on purpose
    needs_camera = False  # looks at a frame only when it is delivered

    def __init__(self, kind: str, env, dqn=None, pid_gains: PIDGains = PIDGains()):
        self.kind, self.env = kind, env
        if kind == "dqn":
            from rfwm.baselines.dqn import DQNPolicy

            q, cfg = dqn
            self.policy = DQNPolicy(q, cfg.frames)
        else:
            self.pid = PIDLaneFollower(pid_gains, theta=env.theta)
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
            self.last = (
                self.policy.act(obs, info) if self.kind == "dqn" else self.pid.act(info["camera"]).astype(np.float32)
            )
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


def _model_path(path: Path | None, shipped: str) -> Path:
    """The file a run names, else the shipped model ``shipped``."""
    return Path(path) if path is not None else shipped_model(shipped)


def _load_cjepa(spec, models: dict):
    from rfwm.cjepa.trainer import model_from_checkpoint

    path = _model_path(spec.cjepa, "cjepa_e1")
    models["cjepa"] = str(path)
    return model_from_checkpoint(path)[0]


def build_proposed(spec, env) -> tuple[LatentController, dict]:
    """C-JEPA (``spec.cjepa``) + W-JEPA of ``spec.repr`` (``spec.wjepa``) + the predictive
    scheduler of ``spec.scheduler_config()``; ``spec.overlap`` its background imagination.
    With another ``spec.scheduler`` the same C-JEPA runs that schedule instead
    (:func:`build_ablation`)."""
    from rfwm.link.scheduling import PredictiveScheduler
    from rfwm.wjepa.model_io import load_wjepa

    models: dict = {}
    cj = _load_cjepa(spec, models)
    if spec.scheduler != "predictive":
        return build_ablation(spec, env, cj), models
    path = _model_path(spec.wjepa, f"wjepa_{spec.repr}")
    wj = load_wjepa(path)
    if wj.repr_cfg.kind != spec.repr:
        from rfwm.infra.errors import InputError

        raise InputError(
            f"--wjepa {path}: expected a W-JEPA on the --repr representation {spec.repr!r}, got one on {wj.repr_cfg.kind!r}"
        )
    models["wjepa"] = str(path)
    return LatentController(cj, wj, PredictiveScheduler(spec.scheduler_config()), overlap=spec.overlap), models


def build_ablation(spec, env, cjepa) -> LatentController:
    """C-JEPA with the schedule ``spec.scheduler`` names in place of W-JEPA's: the rule of
    :mod:`rfwm.link.scheduling` on a last-value, linear-AR or oracle forecast (over the
    ``max_skips`` steps the rule can look ahead), a fixed period ``spec.period``, or always."""
    from rfwm.link.forecasters import LastValueForecaster, LinearARForecaster, OracleForecaster
    from rfwm.link.scheduling import PeriodicScheduler, PredictiveScheduler

    name = spec.scheduler
    if name == "periodic":
        return LatentController(cjepa, scheduler=PeriodicScheduler(spec.period), overlap=spec.overlap)
    if name == "always":
        return LatentController(cjepa, overlap=spec.overlap)
    cfg = spec.scheduler_config()
    horizon = max(cfg.max_skips, 1)
    forecaster = {
        "last-value": lambda: LastValueForecaster(horizon),
        "linear-ar": lambda: LinearARForecaster(horizon),
        "oracle": lambda: OracleForecaster(env, horizon),
    }[name]()
    return LatentController(cjepa, scheduler=PredictiveScheduler(cfg), overlap=spec.overlap, forecaster=forecaster)


def build_always(spec, env) -> tuple[LatentController, dict]:
    """C-JEPA (``spec.cjepa``) sending its embedding every step."""
    models: dict = {}
    return LatentController(_load_cjepa(spec, models)), models


def build_dqn(spec, env) -> tuple[HoldingController, dict]:
    """The DQN (``spec.dqn``) on the CarRacing-style image of every delivered frame."""
    from rfwm.baselines.dqn import load_dqn

    path = _model_path(spec.dqn, "dqn_e1")
    return HoldingController("dqn", env, load_dqn(path)), {"dqn": str(path)}


def build_pid(spec, env) -> tuple[HoldingController, dict]:
    """The PID lane follower on the camera image (no model file), cruising at
    ``spec.pid_cruise`` m/s."""
    return HoldingController("pid", env, pid_gains=PIDGains(v_cruise=spec.pid_cruise)), {}


def build_vit(spec, env) -> tuple[TokenController, dict]:
    """The ViT-token predictive baseline (``spec.vit``)."""
    from rfwm.baselines.vit import load_vit

    path = _model_path(spec.vit, "vit_e1")
    return TokenController(load_vit(path)[0]), {"vit": str(path)}


@dataclass(frozen=True)
class ControllerEntry:
    """One registered controller. ``build(spec, env) -> (controller, {model: file})``;
    ``action_mode`` the :class:`rfwm.sim_bridge.robot.env.RoadLoopEnv` action mode it needs;
    ``latent``: C-JEPA in the loop (it can carry the resilience pipeline); ``predictive``:
    W-JEPA's forecast and the predictive scheduler decide its uplinks (its representation and
    scheduler are part of the run's record)."""

    name: str
    description: str
    build: Callable
    action_mode: str = "discrete"
    latent: bool = False
    predictive: bool = False


CONTROLLERS: dict[str, ControllerEntry] = {
    e.name: e
    for e in (
        ControllerEntry(
            "proposed",
            "C-JEPA + W-JEPA + predictive scheduler (--scheduler: another schedule)",
            build_proposed,
            latent=True,
            predictive=True,
        ),
        ControllerEntry("always", "C-JEPA sending every step", build_always, latent=True),
        ControllerEntry("dqn", "DQN on the image of every step", build_dqn),
        ControllerEntry(
            "pid", "PID lane follower on the camera image of every step", build_pid, action_mode="continuous"
        ),
        ControllerEntry("vit", "ViT tokens every step, predicted tokens when an uplink is lost", build_vit),
    )
}
