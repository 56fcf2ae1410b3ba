"""Named evaluation scenarios E1-E4 (radio perturbations of the paper's Sec. IV).

Each scenario fixes the scene, the radio configuration and the serving-AP policy:

* **E1** nominal: default scene, 2.14 GHz, serving AP fixed to ``ap_sw`` (training conditions).
* **E2** additional scatterers: five extra metal/concrete/wood objects close to the road,
  present in the radio scene and (same description) in the visual world.
* **E3** access-point handover: the serving AP is the strongest site with 3 dB hysteresis,
  so it changes during the lap.
* **E4** carrier shift: 1.9 GHz (default) or 2.6 GHz (``carrier=2.6e9``); the AP arrays
  keep their physical (2.14 GHz half-wavelength) spacing.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from rfwm.infra.errors import InputError

from rfwm.sim_bridge.radio.config import RadioConfig
from rfwm.sim_bridge.scene.description import SceneDescription, default_scene, e2_extra_scatterers

E1_SERVING_SITE = 0  # ap_sw


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    scene: SceneDescription
    radio: RadioConfig
    serving_policy: str = "fixed"
    fixed_site: int = E1_SERVING_SITE
    allowed_carriers_hz: tuple[float, ...] = ()

    def to_dict(self) -> dict:
        return {"name": self.name, "description": self.description, "scene_name": self.scene.name,
                "scene_hash": self.scene.hash(), "radio": dataclasses.asdict(self.radio),
                "serving_policy": self.serving_policy, "fixed_site": self.fixed_site}


SCENARIO_NAMES = ("E1", "E2", "E3", "E4")
E4_CARRIERS_HZ = (1.9e9, 2.6e9)


def get_scenario(name: str, carrier_hz: float | None = None) -> Scenario:
    """The named scenario; ``carrier_hz`` overrides the carrier (E4 accepts 1.9 or 2.6 GHz)."""
    key = name.strip().upper()
    if key not in SCENARIO_NAMES:
        raise InputError(f"unknown scenario {name!r}; valid scenarios: {', '.join(SCENARIO_NAMES)}")
    scene = default_scene()
    radio = RadioConfig()
    if key == "E1":
        sc = Scenario("E1", "nominal: default scene at 2.14 GHz, fixed serving AP", scene, radio)
    elif key == "E2":
        sc = Scenario("E2", "additional scatterers near the road (radio and visual scene)",
                      scene.with_extra_scatterers(e2_extra_scatterers()), radio)
    elif key == "E3":
        sc = Scenario("E3", "access-point handover: strongest site with 3 dB hysteresis", scene, radio,
                      serving_policy="strongest")
    else:
        sc = Scenario("E4", "carrier shift to 1.9 GHz or 2.6 GHz", scene, radio.with_carrier(E4_CARRIERS_HZ[0]),
                      allowed_carriers_hz=E4_CARRIERS_HZ)
    if carrier_hz is not None:
        if not (1e8 <= carrier_hz <= 1e11):
            raise InputError(f"carrier must be between 0.1 and 100 GHz, got {carrier_hz:g} Hz")
        if sc.allowed_carriers_hz and not any(abs(carrier_hz - c) < 1e3 for c in sc.allowed_carriers_hz):
            raise InputError(f"scenario {key} tests carriers {', '.join(f'{c/1e9:g} GHz' for c in sc.allowed_carriers_hz)}, "
                             f"got {carrier_hz/1e9:g} GHz")
        sc = dataclasses.replace(sc, radio=sc.radio.with_carrier(carrier_hz))
    return sc
