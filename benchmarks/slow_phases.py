"""Where the closed loops lose time: slow phases of the lap, per schedule, from trace.csv.

A slow phase is a stretch of at least 1 s after the first 3 s in which the robot's speed
(from consecutive trace positions) stays below ``--speed`` m/s. For every run directory
below RUNS (``metrics.json`` + ``trace.csv``) it records the lap time, the time spent in
slow phases, where along the lap they start and the share of steering actions in them
(steer right / left: with discrete actions every steering step coasts), then prints one
table per scenario and run name (the directory name without ``_s<seed>``).

    .venv/bin/python benchmarks/slow_phases.py runs/schedules > benchmarks/schedule_report/slow_phases.md
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

STEP_S = 0.035


def slow_phases(trace: np.ndarray, speed: float, start_s: float = 3.0, min_s: float = 1.0) -> list[dict]:
    """[{start lap fraction, seconds, steering share}] of one run's trace."""
    v = np.hypot(np.diff(trace["x"]), np.diff(trace["y"])) / STEP_S
    slow = (v < speed) & (trace["time_s"][1:] > start_s)
    out, i = [], 0
    while i < slow.size:
        if not slow[i]:
            i += 1
            continue
        j = i
        while j < slow.size and slow[j]:
            j += 1
        if (j - i) * STEP_S >= min_s:
            actions = trace["action"][i:j].astype(int)
            out.append(
                {
                    "lap": float(trace["lap_completion"][i]),
                    "seconds": (j - i) * STEP_S,
                    "steering": float(np.isin(actions, (1, 2)).mean()),
                }
            )
        i = j
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--speed", type=float, default=0.25, help="m/s below which the robot is slow")
    a = ap.parse_args()
    groups: dict[tuple, list] = {}
    for m_path in sorted(a.runs.rglob("metrics.json")):
        m = json.loads(m_path.read_text())
        if "controller" not in m or not (m_path.parent / "trace.csv").exists():
            continue
        trace = np.genfromtxt(m_path.parent / "trace.csv", delimiter=",", names=True, dtype=None, encoding=None)
        name = re.sub(r"_s\d+$", "", m_path.parent.name)
        groups.setdefault((m["scenario"], name), []).append((m, slow_phases(trace, a.speed)))
    print(f"# Slow phases (speed < {a.speed:g} m/s for >= 1 s after the first 3 s)\n")
    print(f"From the runs under `{a.runs}`.\n")
    for scenario in sorted({k[0] for k in groups}):
        print(f"## {scenario}\n")
        print(
            "| run | runs | laps | lap time (s) | runs with a slow phase | slow time per run (s) | where (lap) | steering share |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for (sc, name), runs in sorted(groups.items()):
            if sc != scenario:
                continue
            times = [m["completion_time_s"] for m, _ in runs if m["completion_time_s"] is not None]
            phases = [p for _, ps in runs for p in ps]
            with_slow = sum(1 for _, ps in runs if ps)
            where = sorted({round(p["lap"], 1) for p in phases})
            lap = f"{np.mean(times):.1f} ({min(times):.1f}-{max(times):.1f})" if times else "—"
            steer = f"{np.mean([p['steering'] for p in phases]):.2f}" if phases else "—"
            print(
                f"| {name} | {len(runs)} | {len(times)} | {lap} | {with_slow} | "
                f"{sum(p['seconds'] for p in phases) / len(runs):.1f} | {', '.join(f'{w:.1f}' for w in where) or '—'} | {steer} |"
            )
        print()


if __name__ == "__main__":
    main()
