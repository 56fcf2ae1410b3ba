"""One closed-loop run: its spec, and the run that writes its directory.

``run_closed_loop(spec, output)`` builds the scenario's world (robot + channel atlas), the
controller of :data:`rfwm.experiments.controllers.CONTROLLERS`, runs
:func:`rfwm.experiments.loop.simulate` and writes ``output/``:

* ``config.json``: what the run used (scenario, env scenario, scheduler, losses, models,
  link, perturbation, resilience) and the resolved spec under ``"spec"``;
* ``trace.csv``: per step the columns of :data:`rfwm.experiments.loop.TRACE_KEYS` and the
  scheduler's reason;
* ``trajectory.png``, ``power.png`` and, with the resilience pipeline, ``resilience.png``;
* ``metrics.json`` last: its presence marks a finished run.

Example::

    spec = ClosedLoopSpec(scenario="E1", controller="pid", max_steps=300)
    m = run_closed_loop(spec, Path("runs/e1/pid_s0"))
    m["uplink_rounds"], m["lap_completion"]
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from rfwm.experiments.controllers import CONTROLLERS, ControllerEntry
from rfwm.experiments.memory_floors import check_trace_memory
from rfwm.experiments.radio import scene_param
from rfwm.experiments.scenarios import ScenarioEntry, loop_scenario
from rfwm.experiments.spec import Spec, param
from rfwm.infra.errors import InputError
from rfwm.link.nr.config import POWER_CONTROL, NRLinkConfig
from rfwm.link.registry import LINKS
from rfwm.link.scheduling import RULES, SCHEDULERS, SchedulerConfig
from rfwm.resilience.config import MODES, DetectorConfig, ResilienceConfig
from rfwm.wjepa.features import REPRESENTATIONS


@dataclass(frozen=True)
class ClosedLoopSpec(Spec):
    """Everything one closed-loop run depends on (``config.json`` records it under ``"spec"``).
    Field names are the ``rfwm closed-loop`` long flags (``-`` -> ``_``), as in sweep grids."""

    scenario: str = param(
        "E1",
        "E1 nominal, E2 scatterers, E3 AP handover, E4 carrier (--carrier 1.9e9|2.6e9), "
        "E5 representations (--repr), E6 forced consecutive uplink losses (--losses), "
        "E7 illumination change, E8 mud on the camera (from --onset).",
    )
    scene: Path | None = scene_param()
    carrier: float | None = param(None, "Carrier in Hz (E4: 1.9e9 or 2.6e9); none: the scenario's.")
    controller: str = param(
        "proposed",
        "proposed: C-JEPA + W-JEPA + predictive scheduler; always: C-JEPA sending "
        "every step; dqn / pid: image every step; vit: ViT tokens every step, "
        "predicted tokens when an uplink is lost.",
        choices=tuple(CONTROLLERS),
    )
    repr: str = param("csi", "W-JEPA representation (proposed controller).", choices=REPRESENTATIONS)
    laps: int = param(1, "Laps to drive.", minimum=1)
    max_steps: int = param(4000, "Step limit (35 ms each).", minimum=1)
    scheduler: str = param(
        "predictive",
        "Proposed controller's uplink schedule: predictive = the rule on W-JEPA's forecast; "
        "last-value / linear-ar / oracle = the same rule on p_hat = p_t, an AR fit of log p_t, "
        "or the true future p_t; periodic = every --period-th step; always = every step.",
        choices=SCHEDULERS,
    )
    period: int = param(3, "Scheduler periodic: transmit every k-th step.", minimum=1)
    min_skips: int = param(SchedulerConfig.min_skips, "Scheduler: skips after each uplink.", minimum=0)
    max_skips: int = param(SchedulerConfig.max_skips, "Scheduler: most consecutive skips.", minimum=0)
    margin: float = param(
        SchedulerConfig.margin,
        "Scheduler: transmit early when p_t <= (1 + margin) x the lowest forecast power left.",
        minimum=-0.99,
    )
    rule: str = param(
        SchedulerConfig.rule,
        "Scheduler: early-uplink test; margin = the --margin test; renewal = transmit early only if it "
        "saves more than the extra uplinks it causes (mean power / (max skips + 1) per step early).",
        choices=RULES,
    )
    losses: int | None = param(
        None,
        "Consecutive uplink attempts lost from --loss-start; none: the scenario's (E6: forced losses, else 0).",
        minimum=0,
    )
    loss_start: int = param(
        380, "Step at which the forced losses start (step 380 is just before the first bend of the E1 lap).", minimum=0
    )
    adapt: bool = param(
        ResilienceConfig.adapt, "E7/E8: adaptive resilience on, or detect and log only.", flag="--adapt/--no-adapt"
    )
    mode: str = param(
        ResilienceConfig.mode,
        "Adaptation on detection: auto = HSV re-alignment, VAE repair if that does not restore consistency.",
        choices=MODES,
    )
    ratio: float = param(ResilienceConfig.ratio, "E8: VAE adaptation data ratio r = |D|/|D_past|, in (0, 1].")
    epochs: int = param(ResilienceConfig.epochs, "E8: VAE adaptation epochs E.")
    onset: int = param(250, "E7/E8: step at which the perturbation starts.", minimum=0)
    vae: Path | None = param(None, "Repair VAE checkpoint; none: the shipped vae_e1.")
    detector: Path | None = param(None, "Detector calibration JSON; none: the shipped detector_e1.")
    cjepa: Path | None = param(None, "C-JEPA checkpoint; none: the shipped cjepa_e1.")
    wjepa: Path | None = param(None, "W-JEPA checkpoint; none: the shipped wjepa_<repr>.")
    pid_cruise: float = param(
        0.5,
        "PID controller: cruise speed in m/s, slowed in curves (0.5 = the robot's top speed, the fastest "
        "lap on calibration seeds; 0.33 laps in about the paper's PID time).",
        minimum=0.05,
        maximum=0.5,
    )
    dqn: Path | None = param(None, "DQN checkpoint; none: the shipped dqn_e1.")
    vit: Path | None = param(None, "ViT checkpoint; none: the shipped vit_e1.")
    spacing: float | None = param(None, "Channel atlas grid spacing in m; none: the atlas's default grid.")
    link: str = param(
        "nr",
        "Link model: nr = 5G NR link layer (Sionna SYS BLER tables, link adaptation, HARQ, deadline); "
        "ideal = payload / Shannon rate, never a packet error.",
        choices=LINKS,
    )
    scs: int = param(NRLinkConfig.scs_khz, "NR link: subcarrier spacing in kHz (15, 30 or 60).")
    mcs_table: int = param(NRLinkConfig.mcs_table, "NR link: MCS table of TS 38.214 (1: 64-QAM, 2: 256-QAM).")
    bler_target: float = param(NRLinkConfig.bler_target, "NR link: link adaptation's TB error-rate target, in (0, 1).")
    power_control: str = param(
        NRLinkConfig.power_control,
        "NR uplink power: target = rfwm's target power p_t; open-loop = 3GPP TS 38.213 open-loop rule.",
        choices=POWER_CONTROL,
    )
    overlap: bool = param(
        True,
        "Proposed controller: imagine the next forecast on a second CPU thread while the "
        "robot's physics step runs (identical results, ~15 % faster on 2 cores). Turn off "
        "when several runs share the CPUs.",
        flag="--overlap/--no-overlap",
    )
    seed: int = param(0, "Random seed (recorded in config.json).")
    detector_logging: bool = param(False, "Calibration: log Delta_t and the lens check, never fire, never adapt.")
    detector_window: int = param(DetectorConfig.window, "Calibration: K, steps of the inconsistency window.", minimum=1)

    def __post_init__(self):
        if isinstance(self.scenario, str):
            object.__setattr__(self, "scenario", self.scenario.strip().upper())

    def validate(self) -> "ClosedLoopSpec":
        super().validate()
        loop_scenario(self.scenario)
        check_trace_memory(self.max_steps)
        if self.scheduler != "predictive" and not CONTROLLERS[self.controller].predictive:
            raise InputError(
                f"--scheduler {self.scheduler} needs --controller proposed (the schedule replaces its W-JEPA), "
                f"got --controller {self.controller}"
            )
        if self.scheduler != "periodic" and self.period != type(self).field_default("period"):
            raise InputError(f"--period is for --scheduler periodic, got --scheduler {self.scheduler}")
        if self.scheduler == "periodic" and self.period > self.max_steps:
            raise InputError(f"--period: expected at most --max-steps ({self.max_steps}) steps, got {self.period}")
        if self.link == "nr":
            self.nr_config()
        return self

    def nr_config(self) -> NRLinkConfig:
        """The NR link's settings (validated)."""
        return NRLinkConfig(
            scs_khz=self.scs, mcs_table=self.mcs_table, bler_target=self.bler_target, power_control=self.power_control
        ).validate()

    def scenario_entry(self) -> ScenarioEntry:
        return loop_scenario(self.scenario)

    def controller_entry(self) -> ControllerEntry:
        return CONTROLLERS[self.controller]

    def scheduler_config(self) -> SchedulerConfig:
        """The predictive scheduler's config (validated)."""
        return SchedulerConfig(
            min_skips=self.min_skips, max_skips=self.max_skips, margin=self.margin, rule=self.rule
        ).validate()

    def uses_wjepa(self) -> bool:
        """W-JEPA forecasts in this run (the proposed controller's predictive schedule)."""
        return self.controller_entry().predictive and self.scheduler == "predictive"

    def schedule_record(self) -> dict | None:
        """What config.json records as the run's uplink schedule (None: every step, not a
        choice of the run)."""
        if not self.controller_entry().predictive:
            return None
        if self.scheduler in ("periodic", "always"):
            return {"name": self.scheduler, "period": self.period if self.scheduler == "periodic" else 1}
        return {"name": self.scheduler, **self.scheduler_config().to_dict()}

    def forced_losses(self) -> int:
        """Consecutive uplink attempts lost: ``losses``, or the scenario's."""
        return self.scenario_entry().forced_losses if self.losses is None else self.losses


@dataclass
class LoopSetup:
    """What a run resolves from its spec before the world is built."""

    scenario: ScenarioEntry
    controller: ControllerEntry
    scheduler: SchedulerConfig
    losses: int
    perturbation: object  # rfwm.sim_bridge.robot.perturbations.VisualPerturbation
    models: dict = dataclasses.field(default_factory=dict)
    make_resilience: Callable | None = None
    resilience: dict | None = None


def load_detector(
    path: Path | None = None, calibrating: bool = False, window: int = DetectorConfig.window, vae: Path | None = None
) -> tuple[DetectorConfig, str | None]:
    """The detector config and the file it came from. Calibrating: one that logs Delta_t and
    the lens check (its core map from the VAE's D_past, ``vae`` or the shipped vae_e1) and
    never fires (no file). Else the calibration at ``path`` (default: the shipped detector_e1).

    Example::

        cfg, path = load_detector()               # the shipped calibration
    """
    from rfwm.infra.model_registry import shipped_model

    if calibrating:
        from rfwm.resilience.lens import core_pixels, pack_core
        from rfwm.resilience.vae import load_vae

        past = load_vae(Path(vae) if vae is not None else shipped_model("vae_e1"))[1]
        return DetectorConfig(
            window=window, threshold=float("inf"), lens_core=pack_core(core_pixels(past.mean(axis=0)))
        ), None
    path = Path(path) if path is not None else shipped_model("detector_e1")
    if not path.exists():
        raise InputError(f"{path}: no detector calibration (run: rfwm calibrate-detector -o {path})")
    try:
        d = json.loads(path.read_text())["detector"]
        if d.get("alpha") is not None:
            d["alpha"] = tuple(d["alpha"])
        cfg = DetectorConfig(**d)
        cfg.weights()
        numbers = {k: v for k, v in d.items() if isinstance(v, float)} | {"alpha": max(cfg.alpha or (0.0,))}
        bad = [k for k, v in numbers.items() if math.isnan(v) or (k != "lens_threshold" and math.isinf(v))]
        if bad:
            raise ValueError(f"non-finite {', '.join(sorted(bad))}")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a detector calibration ({type(exc).__name__}: {exc})") from None
    return cfg, str(path)


def prepare_resilience(spec: ClosedLoopSpec, models: dict) -> tuple[Callable, dict]:
    """Validated resilience config, detector and VAE (before the world is built); returns
    (make(agent, theta) -> AdaptiveResilience, the config record). Adds the VAE and detector
    files to ``models``."""
    from rfwm.infra.model_registry import shipped_model
    from rfwm.resilience.mechanism import AdaptiveResilience
    from rfwm.resilience.vae import load_vae

    cfg = ResilienceConfig(
        adapt=spec.adapt and not spec.detector_logging,
        mode=spec.mode,
        ratio=spec.ratio,
        epochs=spec.epochs,
        seed=spec.seed,
    ).validate()
    det_cfg, det_path = load_detector(spec.detector, spec.detector_logging, spec.detector_window, spec.vae)
    vae = past = None
    rate = 0.0
    if cfg.adapt and cfg.mode in ("auto", "vae"):
        vae_path = Path(spec.vae) if spec.vae is not None else shipped_model("vae_e1")
        vae, past, meta = load_vae(vae_path)
        rate = float(meta.get("seconds_per_sample_epoch", 0.0))
        models["vae"] = str(vae_path)
    if det_path:
        models["detector"] = det_path

    def make(agent, theta):
        return AdaptiveResilience(agent, theta, det_cfg, cfg, vae, past, vae_seconds_per_sample_epoch=rate)

    return make, {
        **cfg.to_dict(),
        "seconds_per_sample_epoch": cfg.seconds_per_sample_epoch or rate,
        "detector": det_cfg.to_dict(),
    }


def prepare(spec: ClosedLoopSpec) -> LoopSetup:
    """Step 1: the scenario, the controller entry, the scheduler, the forced losses, the
    camera perturbation and (latent controllers under a perturbation or calibrating) the
    resilience pipeline."""
    entry = spec.scenario_entry()
    setup = LoopSetup(
        entry,
        spec.controller_entry(),
        spec.scheduler_config(),
        spec.forced_losses(),
        entry.visual_perturbation(spec.onset),
    )
    if setup.controller.latent and (setup.perturbation.kind != "none" or spec.detector_logging):
        setup.make_resilience, setup.resilience = prepare_resilience(spec, setup.models)
    return setup


def build_env(spec: ClosedLoopSpec, setup: LoopSetup, atlas_progress: Callable[[int, int], None] | None = None):
    """Step 2: the robot world of the scenario's env scenario, in the controller's action
    mode; ``atlas_progress(done, total)`` reports a channel atlas being built."""
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv

    grid = GridConfig() if spec.spacing is None else GridConfig(spacing=spec.spacing)
    return RoadLoopEnv(
        setup.scenario.world,
        carrier_hz=spec.carrier,
        action_mode=setup.controller.action_mode,
        max_steps=spec.max_steps,
        grid=grid,
        laps=spec.laps,
        atlas_progress=atlas_progress,
        perturbation=setup.perturbation,
        scene_file=spec.scene,
    )


def build_controller(spec: ClosedLoopSpec, setup: LoopSetup, env):
    """Step 3: the registered controller (its model files go into ``setup.models``), with
    the resilience pipeline attached when the run has one."""
    ctrl, models = setup.controller.build(spec, env)
    setup.models.update(models)
    if setup.make_resilience is not None:
        make = setup.make_resilience
        ctrl.attach_resilience(lambda agent: make(agent, env.theta))
    return ctrl


def run_config(spec: ClosedLoopSpec, setup: LoopSetup, link) -> dict:
    """The ``config.json`` record (``rfwm report`` reads ``carrier``, ``scheduler`` and
    ``resilience``); the resolved spec under ``"spec"``, the link model's settings under ``"link"``."""
    from rfwm.experiments.loop import LossSchedule

    return {
        "scenario": spec.scenario,
        "env_scenario": setup.scenario.world,
        "scene": None if spec.scene is None else str(spec.scene),
        "carrier": spec.carrier,
        "controller": spec.controller,
        "repr": spec.repr if spec.uses_wjepa() else None,
        "laps": spec.laps,
        "max_steps": spec.max_steps,
        "scheduler": spec.schedule_record(),
        "losses": LossSchedule(spec.loss_start, setup.losses).to_dict(),
        "models": dict(setup.models),
        "seed": spec.seed,
        "spacing": spec.spacing,
        "link": link.config(),
        "perturbation": setup.perturbation.to_dict(),
        "resilience": setup.resilience,
        "spec": spec.to_dict(),
    }


def run_metrics(spec: ClosedLoopSpec, setup: LoopSetup, ctrl, out: dict, wall: float) -> dict:
    """Step 5: the simulation's metrics with the run's identity, timing and resilience."""
    from rfwm.experiments.loop import power_prediction_error
    from rfwm.infra.constants import CONTROL_STEP_S

    predictive = setup.controller.predictive
    rule = predictive and spec.scheduler not in ("periodic", "always")
    m = out["metrics"]
    m["wall_s"] = wall
    m["realtime_factor"] = m["steps"] * CONTROL_STEP_S / wall
    m["overlap"] = bool(getattr(ctrl, "overlap", False) and spec.uses_wjepa())
    m["power_prediction_L1_W"] = power_prediction_error(out["trace"])
    m["scenario"], m["controller"], m["repr"], m["seed"] = (
        spec.scenario,
        spec.controller,
        spec.repr if spec.uses_wjepa() else None,
        spec.seed,
    )
    m["scheduler"] = spec.scheduler if predictive else None
    m["period"] = spec.period if predictive and spec.scheduler == "periodic" else None
    m["losses"] = setup.losses
    m["loss_start"] = spec.loss_start if setup.losses else None
    m["max_skips"] = setup.scheduler.max_skips if rule else None
    m["min_skips"] = setup.scheduler.min_skips if rule else None
    if setup.perturbation.kind != "none":
        m["perturbation_onset_step"] = spec.onset
        m["adapt"] = bool(setup.resilience and setup.resilience["adapt"])
    if getattr(ctrl, "resilience", None) is not None:
        m["resilience"] = ctrl.resilience.summary()
        m["resilience"]["events"] = ctrl.resilience.events
    return m


def run_title(metrics: dict) -> str:
    """The run's one-line name, e.g. ``E1 proposed (csi), seed 0`` (figures, CLI summary)."""
    m = metrics
    title = f"{m['scenario']} {m['controller']}" + (f" ({m['repr']})" if m.get("repr") else "")
    if m.get("scheduler") not in (None, "predictive"):
        title += f" [{m['scheduler']}" + (f" k={m['period']}" if m.get("period") else "") + "]"
    title += f", seed {m['seed']}"
    if "adapt" in m:
        title += ", adaptation " + ("on" if m["adapt"] else "off")
    return title


def write_trace(out: dict, path: Path) -> None:
    """``trace.csv``: a header of the trace keys and ``reason``, one row per step (%.6g)."""
    from rfwm.infra.io import atomic_path

    tr = out["trace"]
    keys = list(tr.keys())
    with atomic_path(path) as tmp:
        lines = [",".join(keys + ["reason"])]
        for i in range(len(tr["reward"])):
            lines.append(",".join(f"{tr[k][i]:.6g}" for k in keys) + f",{out['reasons'][i]}")
        tmp.write_text("\n".join(lines) + "\n")


def write_figures(spec: ClosedLoopSpec, setup: LoopSetup, env, ctrl, out: dict, output: Path, title: str) -> None:
    """``trajectory.png``, ``power.png`` and, with the resilience pipeline, ``resilience.png``."""
    from rfwm.experiments.plots import plot_resilience, plot_run

    tr = out["trace"]
    plot_run(env.scene, tr, output / "trajectory.png", output / "power.png", title)
    res = getattr(ctrl, "resilience", None)
    if res is not None:
        dcfg = res.detector_cfg
        onset = spec.onset if setup.perturbation.kind != "none" else None
        plot_resilience(tr, dcfg.threshold, res.events, onset, output / "resilience.png", title, dcfg.lens_threshold)


def run_closed_loop(
    spec: ClosedLoopSpec,
    output: Path,
    *,
    progress: Callable[[int], None] | None = None,
    atlas_progress: Callable[[int, int], None] | None = None,
) -> dict:
    """Run one closed loop into ``output`` (see the module docstring) and return its metrics
    (what ``metrics.json`` holds). ``progress(1)`` after every step; ``atlas_progress(done,
    total)`` while a channel atlas is ray traced (only when it is not cached)."""
    import sys

    from rfwm.experiments.loop import LossSchedule, simulate
    from rfwm.infra.io import save_json
    from rfwm.link.registry import make_link

    spec = spec.validate()
    output = Path(output)
    setup = prepare(spec)
    env = build_env(spec, setup, atlas_progress)
    try:
        ctrl = build_controller(spec, setup, env)
        if "torch" in sys.modules:  # a controller with networks: small per-step work, one thread
            sys.modules["torch"].set_num_threads(1)
        link = make_link(spec.link, env, spec.nr_config() if spec.link == "nr" else None)
        output.mkdir(parents=True, exist_ok=True)
        save_json(output / "config.json", run_config(spec, setup, link))
        t0 = time.perf_counter()
        out = simulate(
            env,
            ctrl,
            spec.seed,
            spec.max_steps,
            LossSchedule(spec.loss_start, setup.losses),
            link,
            on_step=None if progress is None else (lambda t: progress(1)),
        )
        m = run_metrics(spec, setup, ctrl, out, time.perf_counter() - t0)
        write_trace(out, output / "trace.csv")
        write_figures(spec, setup, env, ctrl, out, output, run_title(m))
        save_json(output / "metrics.json", m)  # last: its presence marks a finished run
    finally:
        env.close()
    return m
