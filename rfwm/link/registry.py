"""The link models the closed loop can run on, by name (``--link``).

``nr`` (default): the 5G NR link layer, :class:`rfwm.link.nr.NRLink`. ``ideal``: payload /
Shannon rate, never a packet error, :class:`rfwm.link.model.IdealLink`. Both take the
environment's power constants and the carrier and share one interface: ``reset(seed)``,
``uplink(gains, power_w, bits)``, ``downlink(gains, bits)`` -> :class:`rfwm.link.model.Transmission`,
``config()``, ``deadline_s`` and ``handover``.

Example::

    link = make_link("nr", env)          # env: rfwm.sim_bridge.robot.env.RoadLoopEnv
    link.reset(seed=0)
"""

from __future__ import annotations

from rfwm.infra.errors import InputError
from rfwm.link.handover import HandoverConfig
from rfwm.link.model import IdealLink, LinkConfig

LINKS = ("nr", "ideal")


def make_link(name: str, env, nr=None, handover: HandoverConfig = HandoverConfig()):
    """The link model ``name`` for ``env`` (its ``power_cfg`` and its scenario's radio);
    ``nr`` an :class:`rfwm.link.nr.NRLinkConfig` for the NR link (None: defaults)."""
    if name == "ideal":
        return IdealLink(env.power_cfg, LinkConfig(), handover)
    if name == "nr":
        from rfwm.link.nr import NRLink, NRLinkConfig

        radio = env.scenario.radio
        return NRLink(env.power_cfg, radio.bandwidth_hz, radio.n_ap_antennas, nr or NRLinkConfig(), handover)
    raise InputError(f"--link: expected one of {', '.join(LINKS)}, got {name!r}")
