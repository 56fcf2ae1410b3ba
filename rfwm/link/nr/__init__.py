"""The 5G NR link layer on Sionna SYS / PHY: settings (:mod:`rfwm.link.nr.config`), lookup
tables built once from Sionna (:mod:`rfwm.link.nr.tables`) and the per-step packet model
(:mod:`rfwm.link.nr.link`)."""

from rfwm.link.nr.config import N_RB_FR1, NRLinkConfig
from rfwm.link.nr.link import NRLink, eesm_db, open_loop_power_w
from rfwm.link.nr.tables import LinkTables, link_tables

__all__ = ["N_RB_FR1", "NRLinkConfig", "NRLink", "eesm_db", "open_loop_power_w", "LinkTables", "link_tables"]
