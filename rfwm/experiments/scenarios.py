"""The evaluation scenarios E1-E8 (the paper's Sec. IV), all defined here.

Each entry of :data:`SCENARIOS` fixes what a closed-loop run under that name changes:

* **E1** nominal: default scene, 2.14 GHz, serving AP fixed to ``ap_sw`` (training conditions).
* **E2** additional scatterers: five extra metal/concrete/wood objects close to the road,
  present in the radio scene and (same description) in the visual world.
* **E3** access-point handover: the serving AP is the strongest site under the A3 event
  (hysteresis and time-to-trigger, :class:`rfwm.link.power.ServingSelector`), so it changes
  during the lap; each change interrupts the link (:class:`rfwm.link.handover.HandoverConfig`).
* **E4** carrier shift: 1.9 GHz (default) or 2.6 GHz (``carrier=2.6e9``); the AP arrays
  keep their physical (2.14 GHz half-wavelength) spacing.
* **E5** representations in the loop, **E6** forced consecutive uplink losses (5 unless the
  run says otherwise), **E7** illumination change, **E8** mud on the camera: on E1's world
  and radio; E7/E8 change the camera from the run's onset step on.

E1-E4 each define a world (scene + radio + serving policy, :func:`get_scenario`); E5-E8 run
on E1's (:attr:`ScenarioEntry.world`).

Example::

    entry = SCENARIOS["E6"]          # world "E1", forced_losses 5
    sc = get_scenario(entry.world)   # Scenario: scene, radio, serving policy
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from rfwm.infra.errors import InputError
from rfwm.sim_bridge.radio.config import RadioConfig
from rfwm.sim_bridge.scene.description import SceneDescription, default_scene, e2_extra_scatterers

E1_SERVING_SITE = 0  # ap_sw
E4_CARRIERS_HZ = (1.9e9, 2.6e9)


@dataclass(frozen=True)
class ScenarioEntry:
    """One named scenario. ``world``: the entry whose scene and radio it runs on (itself for
    E1-E4). ``extra_scatterers``: E2's objects in the scene; ``carrier_hz`` the default
    carrier (None: :class:`RadioConfig`'s), ``allowed_carriers_hz`` those a run may choose
    (empty: any); ``serving_policy`` ``fixed`` (on ``fixed_site``) or ``strongest``;
    ``perturbation`` the camera change from the run's onset on (a
    :class:`rfwm.sim_bridge.robot.perturbations.VisualPerturbation` kind); ``forced_losses``
    the consecutive uplink attempts lost when the run does not say."""

    name: str
    description: str
    world: str
    extra_scatterers: bool = False
    carrier_hz: float | None = None
    allowed_carriers_hz: tuple[float, ...] = ()
    serving_policy: str = "fixed"
    fixed_site: int = E1_SERVING_SITE
    perturbation: str = "none"
    forced_losses: int = 0

    def visual_perturbation(self, onset: int):
        """The camera perturbation of a run whose perturbation starts at step ``onset``."""
        from rfwm.sim_bridge.robot.perturbations import VisualPerturbation

        return VisualPerturbation(self.perturbation, onset if self.perturbation != "none" else 0)


SCENARIOS: dict[str, ScenarioEntry] = {
    e.name: e
    for e in (
        ScenarioEntry("E1", "nominal: default scene at 2.14 GHz, fixed serving AP", "E1"),
        ScenarioEntry(
            "E2", "additional scatterers near the road (radio and visual scene)", "E2", extra_scatterers=True
        ),
        ScenarioEntry(
            "E3",
            "access-point handover: A3 event (3 dB, 100 ms time-to-trigger), 62 ms interruption",
            "E3",
            serving_policy="strongest",
        ),
        ScenarioEntry(
            "E4",
            "carrier shift to 1.9 GHz or 2.6 GHz",
            "E4",
            carrier_hz=E4_CARRIERS_HZ[0],
            allowed_carriers_hz=E4_CARRIERS_HZ,
        ),
        ScenarioEntry("E5", "representations in the loop (E1's world)", "E1"),
        ScenarioEntry("E6", "forced consecutive uplink losses (E1's world)", "E1", forced_losses=5),
        ScenarioEntry("E7", "illumination change from the onset step (E1's world)", "E1", perturbation="illumination"),
        ScenarioEntry("E8", "mud on the camera from the onset step (E1's world)", "E1", perturbation="mud"),
    )
}

#: the scenarios that define a world of their own (scene, radio, serving policy)
SCENARIO_NAMES = tuple(name for name, e in SCENARIOS.items() if e.world == name)
#: every scenario a closed loop runs
LOOP_SCENARIOS = tuple(SCENARIOS)


@dataclass(frozen=True)
class Scenario:
    """A world: the scene, the radio configuration and the serving-AP policy."""

    name: str
    description: str
    scene: SceneDescription
    radio: RadioConfig
    serving_policy: str = "fixed"
    fixed_site: int = E1_SERVING_SITE
    allowed_carriers_hz: tuple[float, ...] = ()

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "description": self.description,
            "scene_name": self.scene.name,
            "scene_hash": self.scene.hash(),
            "radio": dataclasses.asdict(self.radio),
            "serving_policy": self.serving_policy,
            "fixed_site": self.fixed_site,
        }


def _scene_and_radio(scene_file, entry: ScenarioEntry) -> tuple[SceneDescription, RadioConfig]:
    """The built-in yard and the default radio, or those of a user scene file."""
    if scene_file is None:
        return default_scene(), RadioConfig()
    from rfwm.sim_bridge.scene.scene_file import load_scene_file

    if entry.extra_scatterers:
        raise InputError(
            f"--scene: scenario {entry.name} adds scatterers placed for the built-in yard; "
            "add objects to the scene file and run E1 instead"
        )
    user = load_scene_file(scene_file)
    return user.scene, user.radio


def loop_scenario(name: str) -> ScenarioEntry:
    """The closed-loop scenario ``name`` (E1-E8, case and spaces ignored)."""
    key = name.strip().upper()
    if key not in SCENARIOS:
        raise InputError(f"unknown closed-loop scenario {name!r}; valid: {', '.join(LOOP_SCENARIOS)}")
    return SCENARIOS[key]


def get_scenario(name: str, carrier_hz: float | None = None, scene_file=None) -> Scenario:
    """The world of scenario ``name`` (E1-E4); ``carrier_hz`` overrides the carrier (E4
    accepts 1.9 or 2.6 GHz). ``scene_file`` (a user scene file,
    :mod:`rfwm.sim_bridge.scene.scene_file`) replaces the built-in yard and its radio; the
    scenario's serving policy and carrier shift still apply."""
    key = name.strip().upper()
    if key not in SCENARIO_NAMES:
        raise InputError(f"unknown scenario {name!r}; valid scenarios: {', '.join(SCENARIO_NAMES)}")
    e = SCENARIOS[key]
    scene, base = _scene_and_radio(scene_file, e)
    if e.extra_scatterers:
        scene = scene.with_extra_scatterers(e2_extra_scatterers())
    radio = base if e.carrier_hz is None else base.with_carrier(e.carrier_hz)
    description = e.description
    if scene_file is not None:
        description = f"{e.description.split(':')[0]} on scene {scene.name} ({scene_file})"
    sc = Scenario(
        key,
        description,
        scene,
        radio,
        serving_policy=e.serving_policy,
        fixed_site=e.fixed_site,
        allowed_carriers_hz=e.allowed_carriers_hz,
    )
    if carrier_hz is not None:
        if not (1e8 <= carrier_hz <= 1e11):
            raise InputError(f"carrier must be between 0.1 and 100 GHz, got {carrier_hz:g} Hz")
        if sc.allowed_carriers_hz and not any(abs(carrier_hz - c) < 1e3 for c in sc.allowed_carriers_hz):
            raise InputError(
                f"scenario {key} tests carriers {', '.join(f'{c / 1e9:g} GHz' for c in sc.allowed_carriers_hz)}, "
                f"got {carrier_hz / 1e9:g} GHz"
            )
        sc = dataclasses.replace(sc, radio=sc.radio.with_carrier(carrier_hz))
    return sc
