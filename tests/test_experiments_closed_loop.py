"""The closed loop's registries and spec: scenarios E1-E8, the controllers by name, the
spec's defaults, vocabulary and checks; one short library run (slow: builds a small atlas)."""

import dataclasses
import json
import types
from pathlib import Path

import pytest

from rfwm.experiments.closed_loop import ClosedLoopSpec, load_detector
from rfwm.experiments.controllers import CONTROLLERS, HoldingController, LatentController, TokenController
from rfwm.experiments.scenarios import LOOP_SCENARIOS, SCENARIO_NAMES, SCENARIOS, get_scenario, loop_scenario
from rfwm.infra.errors import InputError
from rfwm.link.scheduling import SchedulerConfig
from rfwm.observation import TransformParams
from rfwm.resilience.inconsistency import DetectorConfig
from rfwm.resilience.mechanism import ResilienceConfig


def test_scenario_registry_covers_e1_to_e8():
    assert tuple(SCENARIOS) == LOOP_SCENARIOS == tuple(f"E{i}" for i in range(1, 9))
    assert SCENARIO_NAMES == ("E1", "E2", "E3", "E4")
    world = {k: e.world for k, e in SCENARIOS.items()}
    assert world == {"E1": "E1", "E2": "E2", "E3": "E3", "E4": "E4", "E5": "E1", "E6": "E1", "E7": "E1", "E8": "E1"}
    assert {k for k, e in SCENARIOS.items() if e.extra_scatterers} == {"E2"}
    assert {k: e.serving_policy for k, e in SCENARIOS.items() if e.serving_policy != "fixed"} == {"E3": "strongest"}
    assert {k: e.carrier_hz for k, e in SCENARIOS.items() if e.carrier_hz is not None} == {"E4": 1.9e9}
    assert SCENARIOS["E4"].allowed_carriers_hz == (1.9e9, 2.6e9)
    assert {k: e.perturbation for k, e in SCENARIOS.items() if e.perturbation != "none"} == {
        "E7": "illumination",
        "E8": "mud",
    }
    assert {k: e.forced_losses for k, e in SCENARIOS.items() if e.forced_losses} == {"E6": 5}
    p = SCENARIOS["E8"].visual_perturbation(60)
    assert (p.kind, p.start) == ("mud", 60)
    assert SCENARIOS["E1"].visual_perturbation(60).to_dict()["start"] == 0
    assert loop_scenario(" e6 ") is SCENARIOS["E6"]
    with pytest.raises(InputError, match="valid: E1, E2, E3, E4, E5, E6, E7, E8"):
        loop_scenario("E9")
    with pytest.raises(InputError, match="valid scenarios: E1, E2, E3, E4"):
        get_scenario("E7")  # E5-E8 define no world of their own
    assert get_scenario("E3").serving_policy == "strongest" and get_scenario("E4").radio.carrier_hz == 1.9e9


def test_spec_defaults_come_from_the_configs():
    s = ClosedLoopSpec()
    assert (s.min_skips, s.max_skips) == (SchedulerConfig.min_skips, SchedulerConfig.max_skips)
    assert s.scheduler_config() == SchedulerConfig()
    r = ResilienceConfig()
    assert (s.adapt, s.mode, s.ratio, s.epochs) == (r.adapt, r.mode, r.ratio, r.epochs)
    assert s.detector_window == DetectorConfig.window and s.detector_logging is False
    assert s.overlap is True and s.losses is None
    assert s.forced_losses() == 0 and s.replace(scenario="E6").forced_losses() == 5
    assert s.replace(scenario="E6", losses=2).forced_losses() == 2
    for f in dataclasses.fields(ClosedLoopSpec):
        assert f.metadata["help"] and "[default" not in f.metadata["help"], f.name


def test_spec_speaks_the_cli_and_grid_vocabulary(tmp_path):
    s = ClosedLoopSpec.from_dict(
        {
            "scenario": "e8",
            "repr": "pi",
            "cjepa": str(tmp_path / "c.pt"),
            "vae": "v.pt",
            "detector": "d.json",
            "min_skips": 1,
            "ratio": 0.1,
        }
    ).validate()
    assert s.scenario == "E8" and s.repr == "pi" and s.cjepa == tmp_path / "c.pt" and s.vae == Path("v.pt")
    assert json.loads(json.dumps(s.to_dict()))["cjepa"] == str(tmp_path / "c.pt")
    assert ClosedLoopSpec.from_dict(s.to_dict()) == s
    with pytest.raises(InputError, match="E9"):
        ClosedLoopSpec(scenario="E9").validate()
    with pytest.raises(InputError, match="--controller"):
        ClosedLoopSpec(controller="mpc").validate()
    with pytest.raises(InputError, match="--max-steps"):
        ClosedLoopSpec(max_steps=0).validate()
    with pytest.raises(InputError, match="min_skips"):
        ClosedLoopSpec(min_skips=3, max_skips=2).scheduler_config()
    with pytest.raises(InputError, match="kind"):
        ClosedLoopSpec.from_dict({"kind": "csi"})


def test_every_registered_controller_builds():
    env = types.SimpleNamespace(theta=TransformParams())
    spec = ClosedLoopSpec(overlap=False)
    kinds = {
        "proposed": LatentController,
        "always": LatentController,
        "dqn": HoldingController,
        "pid": HoldingController,
        "vit": TokenController,
    }
    assert set(CONTROLLERS) == set(kinds)
    for name, entry in CONTROLLERS.items():
        ctrl, models = entry.build(spec.replace(controller=name), env)
        assert type(ctrl) is kinds[name], name
        assert all(Path(p).is_file() for p in models.values())
        ctrl.reset()
    assert {n for n, e in CONTROLLERS.items() if e.action_mode == "continuous"} == {"pid"}
    assert {n for n, e in CONTROLLERS.items() if e.latent} == {"proposed", "always"}
    assert {n for n, e in CONTROLLERS.items() if e.predictive} == {"proposed"}
    ctrl, models = CONTROLLERS["proposed"].build(spec.replace(repr="pi"), env)
    assert list(models) == ["cjepa", "wjepa"] and Path(models["wjepa"]).name == "wjepa_pi.pt"
    assert ctrl.wjepa is not None and ctrl.overlap is False
    with pytest.raises(InputError, match="no such checkpoint|not found"):
        CONTROLLERS["dqn"].build(spec.replace(dqn=Path("/nonexistent/dqn.pt")), env)


def test_load_detector(tmp_path):
    cfg, path = load_detector()
    assert Path(path).name == "detector_e1.json" and cfg.threshold < float("inf")
    with pytest.raises(InputError, match="no detector calibration"):
        load_detector(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text('{"detector": {"nonsense": 1}}')
    with pytest.raises(InputError, match="not a detector calibration"):
        load_detector(bad)


@pytest.mark.slow
def test_run_closed_loop_writes_the_run(cache, tmp_path):
    """The library run: progress once per step, the spec and the scenario's forced losses in
    config.json, metrics.json (written last) equal to the returned metrics."""
    from rfwm.experiments.closed_loop import run_closed_loop, run_title

    steps = []
    spec = ClosedLoopSpec(scenario="e6", controller="pid", max_steps=12, loss_start=2, spacing=0.4, seed=1)
    m = run_closed_loop(spec, tmp_path / "run", progress=steps.append)
    assert steps == [1] * 12 and m["steps"] == 12
    files = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "run").iterdir()}
    assert set(files) == {"config.json", "metrics.json", "trace.csv", "trajectory.png", "power.png"}
    assert files["metrics.json"] == max(files.values())
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["spec"] == spec.validate().to_dict() and cfg["spec"]["scenario"] == "E6"
    assert cfg["losses"] == {"start": 2, "count": 5} and cfg["env_scenario"] == "E1" and cfg["models"] == {}
    assert json.loads((tmp_path / "run" / "metrics.json").read_text()) == m and m["losses"] == 5
    assert m["delivered_rounds"] == 12 - 5 and run_title(m) == "E6 pid, seed 1"
