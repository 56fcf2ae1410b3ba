"""Lookup tables of the NR link layer, built once from Sionna SYS / PHY and cached on disk.

For one carrier (PRBs, REs per PRB) and one MCS table, :func:`link_tables` holds, per
direction (``category`` 0 = PUSCH uplink, 1 = PDSCH downlink):

* ``mod_order (2, n_mcs)``, ``coderate (2, n_mcs)`` from ``sionna.phy.nr.utils.MCSDecoderNR``;
* ``tbs, cb_size, num_cb (2, n_mcs, n_prb)`` for an allocation of 1..n_prb PRBs, from
  ``TransportBlockNR.transport_block_size`` (TS 38.214 Sec. 5.1.3.2 / 6.1.4.2);
* ``tbler (2, n_mcs, n_prb, n_snr)`` float32: transport-block error rate at each effective SINR
  of Sionna's interpolation grid (``snr_db = snr_min_db + i * snr_step_db``), from
  ``PHYAbstraction.get_bler`` and TBLER = 1 - (1 - BLER)^num_cb as ``PHYAbstraction`` does;
  ``inf`` where Sionna has no BLER table for the MCS (link adaptation never picks it);
* ``beta (n_mcs,)``: the EESM parameter of each MCS (``sionna.sys.EESM``).

The per-step link (:mod:`rfwm.link.nr.link`) then needs no torch call: a table index is
``clip(round((snr_db - snr_min_db) / snr_step_db), 0, n_snr - 1)``, exactly the quantisation of
``PHYAbstraction.get_idx_from_grid``. Building imports Sionna (~6 s); the tables are stored
under ``$RFWM_CACHE_DIR/nr_link/`` keyed by a hash of their inputs and Sionna's version.

Example::

    t = link_tables(n_prb=51, re_per_prb=156, mcs_table=1)
    t.tbs.shape, t.tbler.shape        # (2, 29, 51), (2, 29, 51, 351)
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from rfwm.infra.io import cache_root, save_npz

TABLES_VERSION = 1
_MEMORY: dict = {}


@dataclass(frozen=True)
class LinkTables:
    """Arrays described in the module docstring; ``snr_min_db``, ``snr_step_db`` define the grid
    and ``sinr_eff_min_db`` / ``sinr_eff_max_db`` the EESM clamp."""

    mod_order: np.ndarray
    coderate: np.ndarray
    tbs: np.ndarray
    cb_size: np.ndarray
    num_cb: np.ndarray
    tbler: np.ndarray
    beta: np.ndarray
    snr_min_db: float
    snr_step_db: float
    sinr_eff_min_db: float
    sinr_eff_max_db: float

    @property
    def n_mcs(self) -> int:
        return int(self.tbs.shape[1])

    @property
    def n_prb(self) -> int:
        return int(self.tbs.shape[2])

    def available(self, category: int) -> np.ndarray:
        """``(n_mcs,)`` bool: MCS indices with a BLER table in this direction."""
        return np.isfinite(self.tbler[category, :, -1, -1])

    def snr_index(self, snr_db):
        """Grid index of an effective SINR [dB] (scalar or array), as Sionna quantises it."""
        idx = np.rint((np.asarray(snr_db, dtype=np.float64) - self.snr_min_db) / self.snr_step_db)
        return np.clip(idx, 0, self.tbler.shape[-1] - 1).astype(np.int64)


def _sionna_version() -> str:
    try:
        return metadata.version("sionna")
    except metadata.PackageNotFoundError:  # pragma: no cover - sionna is a pinned dependency
        return "unknown"


def table_key(n_prb: int, re_per_prb: int, mcs_table: int) -> str:
    """Cache key: a hash of everything the tables depend on."""
    spec = {"v": TABLES_VERSION, "sionna": _sionna_version(), "n_prb": n_prb, "re": re_per_prb, "mcs": mcs_table}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:20]


def link_tables(n_prb: int, re_per_prb: int, mcs_table: int, cache: bool = True) -> LinkTables:
    """The tables for a carrier of ``n_prb`` PRBs with ``re_per_prb`` data REs each and an MCS
    table (1 or 2): from memory, from the disk cache, or built from Sionna (then cached)."""
    key = table_key(n_prb, re_per_prb, mcs_table)
    if key in _MEMORY:
        return _MEMORY[key]
    path = cache_root() / "nr_link" / f"{key}.npz"
    tables = _load(path) if cache and path.is_file() else None
    if tables is None:
        tables = build_tables(n_prb, re_per_prb, mcs_table)
        if cache:
            _save(tables, path)
    _MEMORY[key] = tables
    return tables


def _load(path: Path) -> LinkTables | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        scalars = {k: float(arrays.pop(k)) for k in ("snr_min_db", "snr_step_db", "sinr_eff_min_db", "sinr_eff_max_db")}
        tables = LinkTables(**arrays, **scalars)
    except (OSError, ValueError, KeyError, TypeError):
        return None  # a damaged cache entry is rebuilt
    shapes_ok = tables.tbs.ndim == 3 and tables.tbler.shape[:3] == tables.tbs.shape and tables.beta.ndim == 1
    return tables if shapes_ok else None


def _save(tables: LinkTables, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    save_npz(path, compressed=False, **{k: np.asarray(v) for k, v in tables.__dict__.items()})


def build_tables(n_prb: int, re_per_prb: int, mcs_table: int) -> LinkTables:
    """Evaluate Sionna's MCS decoder, TB sizes, BLER tables and EESM betas on the grid."""
    import torch
    from sionna.sys import EESM, PHYAbstraction

    with torch.no_grad():
        phy = PHYAbstraction()
        n_mcs = int(phy.bler_table_interp.shape[2])
        snr_db = torch.as_tensor(phy._snr_dbs_interp, dtype=torch.float32)
        per_category = [_category_tables(phy, c, mcs_table, n_mcs, n_prb, re_per_prb, snr_db) for c in (0, 1)]
        eesm = EESM()
        beta = eesm.beta_tensor[mcs_table - 1, :n_mcs].double().numpy()
        emin, emax = (10 * np.log10(float(v)) for v in (eesm._sinr_eff_min, eesm._sinr_eff_max))
    stacked = {k: np.stack([t[k] for t in per_category]) for k in per_category[0]}
    return LinkTables(
        **stacked,
        beta=beta,
        snr_min_db=float(phy.snr_db_interp_min_max_delta[0]),
        snr_step_db=float(phy.snr_db_interp_min_max_delta[2]),
        sinr_eff_min_db=float(emin),
        sinr_eff_max_db=float(emax),
    )


def _category_tables(phy, category, mcs_table, n_mcs, n_prb, re_per_prb, snr_db) -> dict:
    """One direction's arrays (see the module docstring)."""
    import torch
    from sionna.phy.nr.utils import MCSDecoderNR, TransportBlockNR

    mcs = torch.arange(n_mcs, dtype=torch.int32)
    mod, rate = MCSDecoderNR()(mcs, mcs_table, category, check_index_validity=False)
    prbs = torch.arange(1, n_prb + 1, dtype=torch.int32)
    coded = mod[:, None].to(torch.int32) * (prbs[None, :] * re_per_prb)
    mod2 = mod[:, None].expand(n_mcs, n_prb)
    tbs, cbs, ncb = TransportBlockNR().transport_block_size(mod2, rate[:, None].expand(n_mcs, n_prb), coded)
    shape = (n_mcs, n_prb, snr_db.numel())
    bler = phy.get_bler(
        mcs[:, None, None].expand(shape),
        mcs_table,
        category,
        cbs[:, :, None].expand(shape),
        torch.pow(10.0, snr_db / 10)[None, None, :].expand(shape),
    )
    one = torch.tensor(1.0, dtype=bler.dtype)
    tbler = torch.where(torch.isinf(bler), bler, one - torch.pow(one - bler, ncb[:, :, None].to(bler.dtype)))
    return {
        "mod_order": mod.numpy().astype(np.int64),
        "coderate": rate.double().numpy(),
        "tbs": tbs.numpy().astype(np.int64),
        "cb_size": cbs.numpy().astype(np.int64),
        "num_cb": ncb.numpy().astype(np.int64),
        "tbler": tbler.numpy().astype(np.float32),
    }
