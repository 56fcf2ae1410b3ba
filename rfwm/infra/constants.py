"""Constants every part of rfwm shares.

``CONTROL_STEP_S`` is the closed loop's period: one robot step, one uplink decision and
one downlink action every 35 ms (the paper's control interval). The physics step, the
channel sampling, the link deadline and every time axis derive from it.
"""

CONTROL_STEP_S = 0.035  # s
