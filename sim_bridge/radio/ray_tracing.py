"""Physics-based uplink CSI from Sionna RT ray tracing.

The robot's uplink (robot -> AP arrays) is obtained by reciprocity: Sionna traces from the
three AP arrays (sources) to the robot positions (targets) in one batched solve, which is
far cheaper than one solve per robot position. For linear, reciprocal media and the same
antennas at both ends the uplink channel equals the traced downlink one.

A solve returns a :class:`PathTable`: per robot position, AP site and path the complex gain
``a`` per AP antenna (synthetic array phases included, no carrier phase), the delay ``tau``
and the unit direction of arrival at the robot. CSI is then

    H[s, m, k] = sum_p a[s, m, p] * exp(-j 2 pi (f_c + f_k) tau[s, p])

the same convention as ``sionna.rt.Paths.cfr(normalize_delays=False)``.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.sim_bridge.radio.config import RadioConfig, SolverConfig
from rfwm.sim_bridge.radio.drjit_setup import import_sionna_rt
from rfwm.sim_bridge.radio.mitsuba_export import export_mitsuba
from rfwm.sim_bridge.scene.description import SceneDescription


@dataclass
class PathTable:
    """Traced paths for N robot positions, S AP sites, M AP antennas, P path slots.

    ``positions`` ``(N, 3)`` float64 [m]; ``a`` ``(N, S, M, P)`` complex64 (0 where invalid);
    ``tau`` ``(N, S, P)`` float64 [s]; ``doa`` ``(N, S, P, 3)`` float32 unit vectors pointing
    from the robot towards where each path arrives from; ``valid`` ``(N, S, P)`` bool.
    """

    positions: np.ndarray
    a: np.ndarray
    tau: np.ndarray
    doa: np.ndarray
    valid: np.ndarray


def csi_from_paths(table: PathTable, radio: RadioConfig) -> np.ndarray:
    """CSI ``(N, S, M, K)`` complex64 from a path table (float64 phases)."""
    f = radio.carrier_hz + radio.subcarrier_offsets_hz()  # (K,)
    phase = np.exp(-2j * np.pi * table.tau[..., None] * f)  # (N, S, P, K)
    phase = np.where(table.valid[..., None], phase, 0.0)
    return np.einsum("nsmp,nspk->nsmk", table.a.astype(np.complex128), phase).astype(np.complex64)


# Receivers per PathSolver call. Sionna keeps the candidate paths of a call in a buffer of
# ``max_num_paths_per_src`` per source shared by all its receivers; 500 receivers overflow
# it (~1.5 % of the paths of an E1 atlas dropped, which ones depending on thread timing), 100
# now and then; 50 and 10 find the same paths, so 50 keeps builds complete and reproducible.
MAX_RECEIVERS_PER_SOLVE = 50


class RayTracer:
    """A Sionna RT scene built from a :class:`SceneDescription`, with the AP arrays placed.

    ``solve(positions)`` traces all AP sites to many robot antenna positions at once.
    Solves are reproducible to the bit: Dr.Jit runs them on one thread (with more, which
    ray's hit survives the path de-duplication depends on timing, and path values differ by
    up to ~2e-5 relative between runs; one thread costs ~1.8x the time on this 2-vCPU host).
    """

    def __init__(
        self, scene: SceneDescription, radio: RadioConfig, solver: SolverConfig, work_dir: str | Path | None = None
    ):
        rt = import_sionna_rt()
        import mitsuba as mi

        self._rt, self._mi = rt, mi
        self.scene_desc, self.radio, self.solver_cfg = scene, radio, solver
        self._tmp = None
        if work_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="rfwm-scene-")
            work_dir = self._tmp.name
        xml = export_mitsuba(scene, Path(work_dir))
        self.scene = rt.load_scene(str(xml), merge_shapes=False)
        self.scene.frequency = radio.carrier_hz
        self.scene.bandwidth = radio.bandwidth_hz
        spacing = radio.ap_spacing_m / radio.wavelength_m  # in wavelengths at this carrier
        self.scene.tx_array = rt.PlanarArray(
            num_rows=radio.ap_rows,
            num_cols=radio.ap_cols,
            vertical_spacing=spacing,
            horizontal_spacing=spacing,
            pattern=radio.ap_pattern,
            polarization="V",
        )
        self.scene.rx_array = rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="V")
        for ap in scene.ap_sites:
            self.scene.add(rt.Transmitter(ap.name, position=mi.Point3f(*ap.position), look_at=mi.Point3f(*ap.look_at)))
        self._solver = rt.PathSolver()
        self._n_rx = 0

    def _set_receivers(self, positions: np.ndarray) -> None:
        rt, mi = self._rt, self._mi
        n = len(positions)
        while self._n_rx > n:
            self._n_rx -= 1
            self.scene.remove(f"robot{self._n_rx}")
        for i in range(n):
            p = mi.Point3f(*map(float, positions[i]))
            if i < self._n_rx:
                self.scene.get(f"robot{i}").position = p
            else:
                self.scene.add(rt.Receiver(f"robot{i}", position=p))
        self._n_rx = n

    def solve(
        self, positions: np.ndarray, chunk: int = MAX_RECEIVERS_PER_SOLVE, progress: Callable[[int], None] | None = None
    ) -> PathTable:
        """Trace robot antenna positions ``(N, 3)`` [m]; returns a :class:`PathTable`.

        Work is done ``chunk`` positions at a time (at most :data:`MAX_RECEIVERS_PER_SOLVE`);
        ``progress(n_done_in_chunk)`` is called after each.
        """
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        chunk = max(1, min(int(chunk), MAX_RECEIVERS_PER_SOLVE))
        import drjit as dr

        threads = dr.thread_count()
        dr.set_thread_count(1)
        try:
            parts = []
            for start in range(0, len(positions), chunk):
                parts.append(self._solve_chunk(positions[start : start + chunk]))
                if progress is not None:
                    progress(len(parts[-1].positions))
        finally:
            dr.set_thread_count(threads)
        return _concat_tables(parts)

    def _solve_chunk(self, positions: np.ndarray) -> PathTable:
        self._set_receivers(positions)
        cfg = self.solver_cfg
        paths = self._solver(
            self.scene,
            max_depth=cfg.max_depth,
            max_num_paths_per_src=cfg.max_num_paths_per_src,
            samples_per_src=cfg.samples_per_src,
            synthetic_array=True,
            los=True,
            specular_reflection=True,
            diffuse_reflection=False,
            refraction=cfg.refraction,
            diffraction=cfg.diffraction,
            edge_diffraction=cfg.diffraction,
            seed=cfg.seed,
        )
        a_re, a_im = paths.a
        a = (np.array(a_re) + 1j * np.array(a_im))[:, 0]  # (N, S, M, P)
        tau = np.array(paths.tau).astype(np.float64)  # (N, S, P)
        valid = np.array(paths.valid).astype(bool)
        if valid.ndim == 5:
            valid = valid[:, 0, :, 0, :]
        theta, phi = np.array(paths.theta_r), np.array(paths.phi_r)
        doa = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)
        a = np.where(valid[:, :, None, :], a, 0).astype(np.complex64)
        tau = np.where(valid, tau, 0.0)
        return PathTable(positions=positions.copy(), a=a, tau=tau, doa=doa.astype(np.float32), valid=valid)


def _concat_tables(parts: list[PathTable]) -> PathTable:
    p = max(t.valid.shape[-1] for t in parts)

    def pad(x, axis):
        w = [(0, 0)] * x.ndim
        w[axis] = (0, p - x.shape[axis])
        return np.pad(x, w)

    return PathTable(
        positions=np.concatenate([t.positions for t in parts]),
        a=np.concatenate([pad(t.a, 3) for t in parts]),
        tau=np.concatenate([pad(t.tau, 2) for t in parts]),
        doa=np.concatenate([pad(t.doa, 2) for t in parts]),
        valid=np.concatenate([pad(t.valid, 2) for t in parts]),
    )
