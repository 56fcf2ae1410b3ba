"""Channel cost and accuracy: direct Sionna RT solves vs the batched atlas build vs atlas queries.

One run measures, on the default E1 scene at 2.14 GHz (depth 3, 200k samples per AP):
* direct: one PathSolver call per robot pose (the anchor), median of several poses;
* atlas build: the batched solve of every grid node plus the solves that locate the path-set
  boundaries in the cells where a strong path appears or vanishes, per node;
* atlas query: CSI (3, 8, 16) at one pose (median of many single queries) and batched;
* accuracy: NMSE of atlas CSI against direct solves at random off-grid road poses (median, 90th
  percentile and worst pose-site pair), with and without the boundary cells.

The atlas is built fresh (in a temporary cache) so its cost is measured. Solves run Dr.Jit
on one thread (bit-reproducible, see ``rfwm.sim_bridge.radio.ray_tracing.RayTracer``); the query is
single-threaded numba.
Run: ``.venv/bin/python benchmarks/bench_channel.py [--quick]``.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="coarser grid (0.3 m) and fewer poses")
    ap.add_argument("--spacing", type=float, default=None, help="atlas grid spacing in m [default 0.15, quick 0.3]")
    ap.add_argument("--poses", type=int, default=None, help="random road poses for the NMSE [default 200, quick 40]")
    args = ap.parse_args()
    spacing = args.spacing or (0.3 if args.quick else 0.15)
    n_poses = args.poses or (40 if args.quick else 200)
    os.environ["RFWM_CACHE_DIR"] = tempfile.mkdtemp(prefix="rfwm-bench-cache-")

    from rfwm.experiments.scenarios import get_scenario
    from rfwm.sim_bridge.radio.atlas import GridConfig, build_atlas
    from rfwm.sim_bridge.radio.config import SolverConfig
    from rfwm.sim_bridge.radio.ray_tracing import MAX_RECEIVERS_PER_SOLVE, RayTracer, csi_from_paths

    sc = get_scenario("E1")
    solver = SolverConfig()
    grid = GridConfig(spacing=spacing)
    road = sc.scene.road
    rng = np.random.default_rng(0)
    s = rng.uniform(0, road.length, n_poses)
    lateral = rng.uniform(-road.half_width, road.half_width, n_poses)
    xy, heading = road.point_at(s)
    xy = xy + lateral[:, None] * np.column_stack([-np.sin(heading), np.cos(heading)])
    pos3 = np.column_stack([xy, np.full(n_poses, sc.scene.robot_antenna_height)])

    print(
        f"{time.strftime('%Y-%m-%d')}, {platform.machine()}, {os.cpu_count()} vCPU, Python {platform.python_version()}; "
        f"scene {sc.scene.name}, {sc.radio.carrier_hz / 1e9:g} GHz, depth {solver.max_depth}, "
        f"{solver.samples_per_src} samples/AP, grid {spacing} m\n"
    )

    tracer = RayTracer(sc.scene, sc.radio, solver)
    tracer.solve(pos3[:1])  # JIT warm-up
    direct = []
    for i in range(5 if args.quick else 10):
        t = time.perf_counter()
        tracer.solve(pos3[i : i + 1])
        direct.append(time.perf_counter() - t)
    t_direct = float(np.median(direct)) * 1e3

    t = time.perf_counter()
    ref_table = tracer.solve(pos3)
    t_batch_direct = (time.perf_counter() - t) * 1e3 / n_poses
    ref = csi_from_paths(ref_table, sc.radio)

    t = time.perf_counter()
    atlas = build_atlas(sc.scene, sc.radio, solver, grid)
    t_build = (time.perf_counter() - t) * 1e3 / atlas.n_nodes
    t_nodes = atlas.meta["node_seconds"] * 1e3 / atlas.n_nodes
    nearest_only = atlas.without_boundaries()

    atlas.csi(xy[0])  # numba compile
    qs = []
    for i in range(2000):
        t = time.perf_counter()
        atlas.csi(xy[i % n_poses])
        qs.append(time.perf_counter() - t)
    t_query = float(np.median(qs)) * 1e3
    t = time.perf_counter()
    for _ in range(20):
        got = atlas.csi(xy)
    t_query_batch = (time.perf_counter() - t) * 1e3 / (20 * n_poses)

    def nmse_db(est):
        return 10 * np.log10(np.sum(np.abs(est - ref) ** 2, axis=(2, 3)) / np.sum(np.abs(ref) ** 2, axis=(2, 3)))

    err_db = nmse_db(got)
    plain_db = nmse_db(nearest_only.csi(xy))
    raw_db = nmse_db(atlas.csi(atlas.node_pos[atlas.nearest_node(xy), :2]))

    print("| case | ms per pose | ratio vs direct solve |\n|---|---|---|")
    for name, v in [
        ("direct solve, one pose per PathSolver call (anchor)", t_direct),
        (f"direct solve, {n_poses} poses, {MAX_RECEIVERS_PER_SOLVE} per call", t_batch_direct),
        (
            f"atlas build, {atlas.n_nodes} nodes + {atlas.meta['n_boundary_solves']} boundary solves, "
            f"{MAX_RECEIVERS_PER_SOLVE} per call",
            t_build,
        ),
        ("of which the node solves", t_nodes),
        ("atlas query, one pose", t_query),
        (f"atlas query, {n_poses} poses batched", t_query_batch),
    ]:
        print(f"| {name} | {v:.4f} | {t_direct / v:.0f}x |")
    print(
        f"\nAtlas vs direct solve at {n_poses} random off-grid road poses x 3 AP sites: "
        f"median NMSE {np.median(err_db):.1f} dB, 90th pct {np.percentile(err_db, 90):.1f} dB, "
        f"worst NMSE {err_db.max():.1f} dB ({atlas.n_boundary_cells} boundary cells).\n"
    )
    print("| atlas query | median NMSE dB | 90th pct dB | worst dB | pairs worse than -10 dB |\n|---|---|---|---|---|")
    for name, v in [
        ("image-source correction + boundary cells", err_db),
        ("image-source correction, nearest node only", plain_db),
        ("uncorrected nearest node", raw_db),
    ]:
        print(
            f"| {name} | {np.median(v):.1f} | {np.percentile(v, 90):.1f} | {v.max():.1f} | "
            f"{int(np.count_nonzero(v > -10))} of {v.size} |"
        )
    print(
        f"\nQuery goal <= 0.1 ms: {'met' if t_query <= 0.1 else 'NOT met'}; "
        f"NMSE goals median <= -25 dB: {'met' if np.median(err_db) <= -25 else 'NOT met'}, "
        f"worst <= -10 dB: {'met' if err_db.max() <= -10 else 'NOT met'}."
    )


if __name__ == "__main__":
    from results import capture  # benchmarks/results.py: the tables as JSON

    with capture("channel"):
        main()
