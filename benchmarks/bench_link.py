"""Link-layer cost per control step: the 5G NR link (both directions) against the ideal link.

Anchor: the control step (35 ms); the goal is <= 0.2 ms of link per step. The channels are the
serving AP's MRC gains along the first 400 steps of an E1 lap (the cached E1 atlas, the robot
driving straight at the PID's cruise speed is not needed: a fixed forward command gives the
same channel statistics). Per step: one uplink packet (latent 4 096 bit, camera frame
98 304 bit or ViT tokens 401 408 bit) and the 64-bit downlink action. Medians of 7 blocks of
400 steps; the lookup tables' cost is reported once: built from Sionna (cold cache) and loaded
from the disk cache (what every later process pays).
Run: ``.venv/bin/python benchmarks/bench_link.py``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

STEPS = 400
BLOCKS = 7


def channel_gains() -> tuple[np.ndarray, np.ndarray, object]:
    """MRC gains (T, K) and target powers (T,) of the serving AP along the lap start, and the env."""
    from rfwm.sim_bridge.robot.env import RoadLoopEnv

    env = RoadLoopEnv("E1", action_mode="continuous", max_steps=STEPS + 1)
    _, info = env.reset(seed=0)
    gains, power = [], []
    for _ in range(STEPS):
        gains.append(info["mrc_gains"][info["serving_ap"]].copy())
        power.append(info["target_power"])
        _, _, term, trunc, info = env.step(np.array([0.25, 0.0], dtype=np.float32))
        if term or trunc:
            _, info = env.reset(seed=0)
    return np.asarray(gains), np.asarray(power), env


def per_step_ms(link, gains, power, bits) -> float:
    blocks = []
    for b in range(BLOCKS + 1):
        link.reset(b)
        t0 = time.perf_counter()
        for g, p in zip(gains, power):
            link.uplink(g, p, bits)
            link.downlink(g, 64)
        if b:  # the first block warms up
            blocks.append((time.perf_counter() - t0) / len(gains) * 1e3)
    return float(np.median(blocks))


def table_costs() -> tuple[float, float]:
    """Seconds to build the NR tables from Sionna in a cold cache, and to load them from disk."""
    from rfwm.link.nr import tables as T

    with tempfile.TemporaryDirectory() as d:
        old = os.environ.get("RFWM_CACHE_DIR")
        os.environ["RFWM_CACHE_DIR"] = d
        try:
            T._MEMORY.clear()
            t0 = time.perf_counter()
            T.link_tables(51, 156, 1)
            build = time.perf_counter() - t0
            T._MEMORY.clear()
            t0 = time.perf_counter()
            T.link_tables(51, 156, 1)
            load = time.perf_counter() - t0
        finally:
            if old is None:
                os.environ.pop("RFWM_CACHE_DIR")
            else:
                os.environ["RFWM_CACHE_DIR"] = old
    return build, load


def main():
    from rfwm.link.registry import make_link

    gains, power, env = channel_gains()
    build, load = table_costs()
    nr, ideal = make_link("nr", env), make_link("ideal", env)
    print(
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} vCPU, Python {platform.python_version()}; "
        f"medians of {BLOCKS} blocks of {len(gains)} E1 steps\n"
    )
    print("| case | ms per step | ratio vs control step (35 ms) |\n|---|---|---|")
    rows = []
    for name, bits in (("latent", 4096), ("camera frame", 98_304), ("ViT tokens", 401_408)):
        for link in (nr, ideal):
            ms = per_step_ms(link, gains, power, bits)
            rows.append((f"{link.name} link, {name} uplink + action downlink", ms))
    for name, ms in rows:
        print(f"| {name} | {ms:.4f} | {35.0 / ms:.0f}x |")
    worst = max(ms for name, ms in rows if name.startswith("nr"))
    print(f"\nNR lookup tables: built from Sionna in {build:.1f} s (cold cache, once), loaded in {1e3 * load:.1f} ms.")
    print(f"\nGoal: NR link <= 0.2 ms per control step: {'met' if worst <= 0.2 else 'NOT met'} (worst {worst:.4f} ms).")
    env.close()


if __name__ == "__main__":
    from results import capture  # benchmarks/results.py: the tables as JSON

    with capture("link"):
        main()
