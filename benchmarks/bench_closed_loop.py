"""Closed-loop speed: one E1 run per controller with every model in the loop.

Anchor: real time (35 ms per control step); ratio = simulated time / wall time. Each
controller drives the first 600 steps of an E1 lap (seed 0, shipped models, 1 thread);
the per-step parts are medians over the same steps: the environment step (physics,
atlas CSI, p_t, reward), the camera frame (render + T_theta; the loop renders only the
frames that are sent, or all of them when a robot-side pipeline watches the camera), the
controller's planning (W-JEPA representation update + C-JEPA imagination + W-JEPA
forecast + scheduler) and acting (C-JEPA filter + actor, or DQN / PID). Before its timed
run each controller drives a 20-step warm-up run in the same process, so one-off costs
(loading numba's compiled-code cache, first allocations) are not spread over the lap; the
process CPU time per step is reported beside the wall time because this VM's vCPU is
sometimes descheduled by the host (steal time), which inflates wall time only. Each
controller's timed run is repeated 3 times (fresh env and controller each, same seed, so
the same trajectory); the table shows the fastest run (the timeit convention: slower runs
carry other tenants' interference, the host's speed drifts ~1.6x within an hour) and the
median ratio of the three.

"proposed" runs with its default overlap: C-JEPA's imagination for the next forecast runs
on a second thread during the physics step (:class:`rfwm.experiments.controllers.LatentController`);
"proposed, no overlap" is the same controller on one thread (the same run, bit for bit).
With the overlap, the process CPU time also counts that thread, polling included, so it
exceeds the wall time. The whole-lap rows alternate the two.
Run: ``.venv/bin/python benchmarks/bench_closed_loop.py``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.infra.model_registry import shipped_model

ROOT = Path(__file__).resolve().parent.parent
STEPS = 600
LAP_LIMIT = 4000  # steps: far more than one E1 lap needs (~1 650)
ROUNDS = 3  # timed runs per controller (the host's speed drifts; see the docstring)


class Timed:
    """Wraps a controller and an env to time plan / act / env.step separately."""

    def __init__(self, inner):
        self.inner, self.t_plan, self.t_act = inner, [], []
        self.payload, self.horizon, self.scheduler = inner.payload, inner.horizon, inner.scheduler

    def __getattr__(self, name):  # everything not timed (holding, resilience hooks, ...)
        return getattr(self.inner, name)

    def reset(self):
        self.inner.reset()

    def plan(self, csi, p):
        t0 = time.perf_counter()
        out = self.inner.plan(csi, p)
        self.t_plan.append(time.perf_counter() - t0)
        return out

    def act(self, obs, info):
        t0 = time.perf_counter()
        out = self.inner.act(obs, info)
        self.t_act.append(time.perf_counter() - t0)
        return out

    def delivered(self, ok):
        self.inner.delivered(ok)

    def executed(self, action):
        self.inner.executed(action)

    def action_plan(self, steps):
        return self.inner.action_plan(steps)


def _forwarded(name: str) -> property:
    """An attribute the loop sets on the env as well as reads (``__getattr__`` only reads)."""
    return property(lambda self: getattr(self.env, name), lambda self, value: setattr(self.env, name, value))


class TimedEnv:
    holding = _forwarded("holding")
    defer_camera = _forwarded("defer_camera")

    def __init__(self, env):
        self.env, self.t_step, self.t_camera = env, [], []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def camera_observation(self):
        t0 = time.perf_counter()
        out = self.env.camera_observation()
        self.t_camera.append(time.perf_counter() - t0)
        return out

    def reset(self, **kw):
        return self.env.reset(**kw)

    def step(self, a):
        t0 = time.perf_counter()
        out = self.env.step(a)
        self.t_step.append(time.perf_counter() - t0)
        return out


def main():
    from rfwm.baselines.dqn import load_dqn
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.experiments.controllers import CONTROLLERS, HoldingController, LatentController
    from rfwm.experiments.loop import simulate
    from rfwm.link.scheduling import PredictiveScheduler, SchedulerConfig
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv
    from rfwm.wjepa.model_io import load_wjepa

    torch.set_num_threads(1)
    cj = model_from_checkpoint(shipped_model("cjepa_e1"))[0]
    rows = []

    def make(name, max_steps=STEPS):
        env = RoadLoopEnv(
            "E1", action_mode=CONTROLLERS[name.split(",")[0]].action_mode, max_steps=max_steps, grid=GridConfig()
        )
        if name.startswith("proposed"):
            ctrl = LatentController(
                cj,
                load_wjepa(shipped_model("wjepa_csi")),
                PredictiveScheduler(SchedulerConfig()),
                overlap=name == "proposed",
            )
        elif name == "always":
            ctrl = LatentController(cj)
        elif name == "dqn":
            ctrl = HoldingController("dqn", env, load_dqn(shipped_model("dqn_e1")))
        else:
            ctrl = HoldingController("pid", env)
        return env, ctrl

    for name in ("proposed", "proposed, no overlap", "always", "dqn", "pid"):
        env, ctrl = make(name)
        simulate(env, ctrl, seed=0, max_steps=20)  # warm-up (see the module docstring)
        env.close()
        laps = []
        for _ in range(ROUNDS):
            env, ctrl = make(name)
            timed, tenv = Timed(ctrl), TimedEnv(env)
            t0, c0 = time.perf_counter(), time.process_time()
            out = simulate(tenv, timed, seed=0, max_steps=STEPS)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            steps = out["metrics"]["steps"]
            med = lambda v: 1e3 * float(np.median(v))  # noqa: E731
            laps.append(
                (
                    1e3 * wall / steps,
                    1e3 * cpu / steps,
                    med(tenv.t_step),
                    med(tenv.t_camera),
                    len(tenv.t_camera) / steps,
                    med(timed.t_plan),
                    med(timed.t_act),
                    steps * CONTROL_STEP_S / wall,
                )
            )
            env.close()
        best = min(laps)
        rows.append((name,) + best + (float(np.median([lap[-1] for lap in laps])),))
    # the goal's own case: one whole E1 lap (until the lap is completed) with every model in the loop
    full = {"proposed": [], "proposed, no overlap": []}
    for _ in range(ROUNDS):
        for name, runs in full.items():
            env, ctrl = make(name, max_steps=LAP_LIMIT)
            t0 = time.perf_counter()
            out = simulate(env, ctrl, seed=0, max_steps=LAP_LIMIT)
            wall = time.perf_counter() - t0
            env.close()
            m = out["metrics"]
            runs.append(
                (m["steps"] * CONTROL_STEP_S / wall, 1e3 * wall / m["steps"], m["steps"], m["completion_time_s"])
            )
    print(
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, Python {platform.python_version()}, "
        f"torch {torch.__version__}; 1 thread; {STEPS} steps of an E1 lap, seed 0; the fastest of {ROUNDS} runs "
        f"per controller (and the median ratio of the {ROUNDS}).\n"
    )
    print(
        "| controller | ms per step (whole loop, mean) | CPU ms per step | env step (median) | camera frame (median) | "
        f"frames rendered | plan (median) | act (median) | ratio vs real time (35 ms) | median ratio of {ROUNDS} runs |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, ms, cpu_ms, env_ms, cam_ms, frac, plan_ms, act_ms, rt, rt_med in rows:
        print(
            f"| {name} | {ms:.2f} | {cpu_ms:.2f} | {env_ms:.2f} | {cam_ms:.2f} | {100 * frac:.0f} % | {plan_ms:.2f} | "
            f"{act_ms:.2f} | {rt:.1f}x | {rt_med:.1f}x |"
        )
    for name, runs in full.items():
        best = max(runs)
        print(
            f"\nOne whole E1 lap, {name} (seed 0, until the lap is completed: {best[2]} steps, "
            f"completion {best[3]:.2f} s): fastest of {ROUNDS} runs {best[1]:.2f} ms per step = {best[0]:.1f}x real "
            f"time; median {float(np.median([f[0] for f in runs])):.1f}x; all runs "
            + ", ".join(f"{f[0]:.1f}x" for f in runs)
            + "."
        )


if __name__ == "__main__":
    from results import capture  # benchmarks/results.py: the tables as JSON

    with capture("closed_loop"):
        main()
