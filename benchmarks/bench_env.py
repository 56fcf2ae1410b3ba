"""Environment speed: RoadLoop-v0 steps per second with render and CSI query, and its parts.

The anchor is real time (one 35 ms control step per 35 ms); the ratio is the real-time
factor. Every figure is the median over repeated blocks of steps, single-threaded (numpy
pools pinned to one thread; PyBullet DIRECT with the TinyRenderer CPU camera).
Run: ``.venv/bin/python benchmarks/bench_env.py [--quick]``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def median_block(fn, n, reps):
    fn()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        ts.append((time.perf_counter() - t) / n)
    return float(np.median(ts)) * 1e3


def _full_ground_render_ms(world, reps):
    """The anchor for the ground frame: the same world with the whole ground box visible
    under the road texture and the frame hidden (the frames are identical, tested)."""
    with world.full_ground_box():
        return median_block(world.render, 200, reps)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args()
    reps = 3 if args.quick else 7

    from rfwm.baselines.pid import PIDLaneFollower
    from rfwm.link.power import required_power
    from rfwm.observation import transform
    from rfwm.sim_bridge.robot.env import RoadLoopEnv

    env = RoadLoopEnv("E1", action_mode="continuous")
    pid = PIDLaneFollower()
    state = {"info": env.reset(seed=0)[1]}

    def env_step_pid():
        obs, r, term, trunc, info = env.step(pid.act(state["info"]["camera"]))
        state["info"] = info
        if term or trunc:
            state["info"] = env.reset(seed=0)[1]
            pid.reset()

    def env_step_fixed():
        _, _, term, trunc, _ = env.step(np.array([0.3, 0.2], np.float32))
        if term or trunc:
            env.reset(seed=0)

    cam = env.world.render()
    pose = env.world.pose()
    csi = env.atlas.csi(pose[:2])
    rows = [
        ("env.step + PID controller (render, T_theta, CSI, p_t)", median_block(env_step_pid, 200, reps)),
        ("env.step, fixed command", median_block(env_step_fixed, 200, reps)),
        ("  physics: one 35 ms step (7 substeps)", median_block(lambda: env.world.step(0.3, 0.1), 200, reps)),
        ("  camera render 64x64 (TinyRenderer)", median_block(env.world.render, 200, reps)),
        (
            "  camera render, the full ground box drawn under the texture (same frames)",
            _full_ground_render_ms(env.world, reps),
        ),
        ("  observation transform T_theta", median_block(lambda: transform(cam), 500, reps)),
        ("  atlas CSI query", median_block(lambda: env.atlas.csi(pose[:2]), 500, reps)),
        ("  target power p_t", median_block(lambda: required_power(csi[0]), 500, reps)),
        ("  PID controller", median_block(lambda: pid.act(cam), 500, reps)),
    ]
    print(
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} vCPU, Python {platform.python_version()}; "
        f"medians of {reps} blocks\n"
    )
    print("| case | ms per step | steps/s | ratio vs real time (35 ms) |\n|---|---|---|---|")
    for name, ms in rows:
        print(f"| {name} | {ms:.3f} | {1e3 / ms:.0f} | {35.0 / ms:.0f}x |")
    sps = 1e3 / rows[0][1]
    print(
        f"\nGoal >= 300 env steps/s including render and CSI query: {'met' if sps >= 300 else 'NOT met'} ({sps:.0f})."
    )
    env.close()


if __name__ == "__main__":
    from results import capture  # benchmarks/results.py: the tables as JSON

    with capture("env"):
        main()
