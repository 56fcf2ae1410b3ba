"""C-JEPA speed: act latency per control step and training updates per second.

Anchor: the 35 ms control step (ratio = how many act() calls fit in one step). Act
latency is observe(image) + act() of the online agent, 1 torch thread, median of 500
calls. Training: median seconds per update (batch 16 x 32 steps) with 1 and 2 threads on
replayed episodes of `data/e1_pid_eps` (or synthetic images when absent).
Run: ``.venv/bin/python benchmarks/bench_cjepa.py``.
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

from rfwm.infra.model_registry import shipped_model


def main():
    from rfwm.cjepa.agent import CJEPAAgent
    from rfwm.cjepa.networks import CJEPA, CJEPAConfig
    from rfwm.cjepa.replay import Replay, align_episode
    from rfwm.cjepa.trainer import TrainConfig, Trainer, model_from_checkpoint

    root = Path(__file__).resolve().parent.parent
    shipped = shipped_model("cjepa_e1")
    model = model_from_checkpoint(shipped)[0] if shipped.exists() else CJEPA(CJEPAConfig())
    rng = np.random.default_rng(0)
    replay = Replay()
    data = root / "data" / "e1_pid_eps"
    if data.exists() and any(data.glob("episode_*.npz")):
        replay.add_dir(data)
    else:
        for _ in range(2):
            t = 200
            replay.add(
                align_episode(
                    {
                        "obs": rng.integers(0, 255, (t + 1, 64, 64, 3), dtype=np.uint8),
                        "action": rng.integers(0, 5, t),
                        "reward": np.zeros(t, np.float32),
                        "terminated": np.zeros(t, bool),
                        "expert_action": rng.integers(0, 5, t),
                    }
                )
            )
    torch.set_num_threads(1)
    agent = CJEPAAgent(model)
    obs = replay.episodes[0]["obs"]
    for i in range(20):
        agent.observe(obs[i])
        agent.act()
    ts = []
    for i in range(500):
        t = time.perf_counter()
        agent.observe(obs[i % len(obs)])
        agent.act()
        ts.append(time.perf_counter() - t)
    act_ms = float(np.median(ts)) * 1e3
    rows = [("act: observe(image) + act(), 1 thread", act_ms)]
    for threads in (1, 2):
        torch.set_num_threads(threads)
        tr = Trainer(CJEPA(CJEPAConfig()), TrainConfig())
        tr.update(replay.sample(rng, 16, 32))
        us = []
        for _ in range(6):
            b = replay.sample(rng, 16, 32)
            t = time.perf_counter()
            tr.update(b)
            us.append(time.perf_counter() - t)
        rows.append((f"training update (16 x 32), {threads} thread(s)", float(np.median(us)) * 1e3))
    print(
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} vCPU, Python {platform.python_version()}, "
        f"torch {torch.__version__}; medians\n"
    )
    print("| case | ms | per second | ratio vs 35 ms step |\n|---|---|---|---|")
    for name, ms in rows:
        print(f"| {name} | {ms:.2f} | {1e3 / ms:.1f} | {35.0 / ms:.1f}x |")


if __name__ == "__main__":
    from results import capture  # benchmarks/results.py: the tables as JSON

    with capture("cjepa"):
        main()
