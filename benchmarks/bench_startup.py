"""Start-up cost of the commands as whole processes, after the set-up (`rfwm warmup`).

Each case starts ``rfwm`` as a user does and times, from the process start, until its first
result: the end of the process for the single-result commands (``--help``, ``example-csi``,
``spectrogram``, ``persistence-image`` on a 600-step CSI file), and the first closed-loop step
for ``closed-loop`` (its step bar, opened by the first step, appearing on stderr; the process
is then stopped). Medians over ``--repeats`` runs with warm caches: numba kernels compiled by
`rfwm warmup`, the E1 channel atlas cached. ``--cold`` adds the representations with an empty
numba cache (what a first call cost before the set-up compiled the kernels).

    .venv/bin/python benchmarks/bench_startup.py [--repeats 3] [--cold] [--quick]
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RFWM = str(Path(sys.executable).parent / "rfwm")
FIRST_RESULT_GOAL_S = 3.0
FIRST_STEP_GOAL_S = 2.0


def children_cpu() -> float:
    """CPU seconds (user + system) of the finished child processes so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def whole_process(args: list[str], cwd: Path, env: dict | None = None) -> tuple[float, float]:
    """(wall, CPU) seconds from starting ``rfwm args`` to its exit (which must be 0)."""
    c0, t0 = children_cpu(), time.perf_counter()
    r = subprocess.run([RFWM, *args], cwd=cwd, env=env, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"rfwm {' '.join(args)} failed: {r.stderr.strip()[-400:]}")
    return elapsed, children_cpu() - c0


def first_step(args: list[str], cwd: Path, marker: str = "closed loop") -> tuple[float, float]:
    """(wall, CPU) seconds from starting ``rfwm closed-loop args`` to its first step (the
    step bar on stderr; the process is stopped there, so CPU includes up to a few ms more)."""
    c0, t0 = children_cpu(), time.perf_counter()
    p = subprocess.Popen([RFWM, "closed-loop", *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    seen = b""
    try:
        while marker.encode() not in seen:
            chunk = os.read(p.stderr.fileno(), 4096)
            if not chunk:
                raise SystemExit(f"rfwm closed-loop {' '.join(args)} ended before its first step: {seen[-400:]!r}")
            seen += chunk
        wall = time.perf_counter() - t0
    finally:
        p.kill()
        p.wait()
    return wall, children_cpu() - c0


def median_of(fn, repeats: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``repeats`` runs after one untimed run (which fills the
    OS page cache, as a user's second command finds it)."""
    fn()
    runs = [fn() for _ in range(repeats)]
    return statistics.median(w for w, _ in runs), statistics.median(c for _, c in runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cold", action="store_true", help="also the representations with an empty numba cache")
    ap.add_argument("--quick", action="store_true", help="one repeat")
    a = ap.parse_args()
    repeats = 1 if a.quick else a.repeats
    with tempfile.TemporaryDirectory(prefix="rfwm-startup-") as tmp:
        d = Path(tmp)
        whole_process(["example-csi", "--steps", "600"], d)
        rows = [
            ("rfwm --help", "exit", median_of(lambda: whole_process(["--help"], d), repeats)),
            ("rfwm example-csi", "exit", median_of(lambda: whole_process(["example-csi", "--force"], d), repeats)),
            (
                "rfwm spectrogram csi.npz",
                "exit",
                median_of(lambda: whole_process(["spectrogram", "csi.npz", "--force"], d), repeats),
            ),
            (
                "rfwm persistence-image csi.npz",
                "exit",
                median_of(lambda: whole_process(["persistence-image", "csi.npz", "--force"], d), repeats),
            ),
            (
                "rfwm closed-loop --controller pid",
                "first step",
                median_of(lambda: first_step(["--controller", "pid", "-o", "run", "--force"], d), repeats),
            ),
            (
                "rfwm closed-loop (proposed)",
                "first step",
                median_of(lambda: first_step(["-o", "run", "--force"], d), repeats),
            ),
        ]
        if a.cold:
            for command in ("spectrogram", "persistence-image"):
                cold = tempfile.mkdtemp(prefix="rfwm-numba-", dir=d)
                env = os.environ | {"RFWM_NUMBA_CACHE_DIR": cold}
                env.pop("NUMBA_CACHE_DIR", None)
                rows.append(
                    (
                        f"rfwm {command} csi.npz, empty numba cache",
                        "exit",
                        whole_process([command, "csi.npz", "--force"], d, env),
                    )
                )
    print(
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} vCPU, Python {platform.python_version()}; "
        f"whole processes, medians of {repeats} after one untimed run; kernels compiled by `rfwm warmup`, "
        f"the E1 atlas cached; load average {os.getloadavg()[0]:.1f} at the end\n"
    )
    print("### Time to the first result\n")
    print("| command | until | seconds | CPU seconds |\n|---|---|---|---|")
    for name, until, (wall, cpu) in rows:
        print(f"| {name} | {until} | {wall:.2f} | {cpu:.2f} |")
    warm = [r for r in rows if "empty numba cache" not in r[0]]
    first_result = max(s for name, until, (s, _) in warm if until == "exit")
    step = max(s for name, until, (s, _) in warm if until == "first step")
    print(
        f"\nGoal first result <= {FIRST_RESULT_GOAL_S:g} s after set-up: "
        f"{'met' if first_result <= FIRST_RESULT_GOAL_S else 'NOT met'} ({first_result:.2f} s, slowest command). "
        f"Goal closed-loop first step <= {FIRST_STEP_GOAL_S:g} s: "
        f"{'met' if step <= FIRST_STEP_GOAL_S else 'NOT met'} ({step:.2f} s)."
    )


if __name__ == "__main__":
    from results import capture  # benchmarks/results.py: the tables as JSON

    with capture("startup"):
        main()
