"""Paper-style tables (mean ± std over seeds) from closed-loop run directories.

``build_report(ReportSpec(runs=Path("runs")), Path("report"))`` scans ``runs`` recursively
for ``metrics.json`` (+ ``config.json``), groups the runs by scenario, carrier, controller,
representation, forced losses and scheduler / adaptation setting, and writes
``report/report.md`` (E1 overall performance; E2-E5, E7, E8 per scenario; E6 reward vs
consecutive losses; the link layer's packets, BLER, MCS, HARQ and latency per direction;
with fixed-period and always-transmit runs, the uplink schedules against the fixed-period
curve of :mod:`rfwm.experiments.schedule_study`; the paper's claims (E1-E4) of
:mod:`rfwm.experiments.paper_claims`), ``summary.csv``, ``summary.json``,
``energy_time.png``, with a schedule study ``schedules.json`` and ``schedules.png``, with the
claims ``claims.json``, and
``report.json`` (the spec and the number of groups). The intervals' resampling has a fixed
seed, so a report is reproducible.

Example::

    r = build_report(ReportSpec(runs=Path("runs/e1")), Path("runs/e1/report"))
    print(r["markdown"])
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rfwm.experiments.spec import Spec, param
from rfwm.infra.errors import InputError

METRIC_KEYS = (
    "completion_time_s",
    "total_reward",
    "uplink_rounds",
    "uplink_energy_J",
    "uplink_latency_ms",
    "downlink_latency_ms",
    "lap_completion",
)
#: the link layer's per-direction metrics (NR link; None on the ideal link where undefined)
LINK_METRIC_KEYS = tuple(
    f"{d}_{k}"
    for d in ("uplink", "downlink")
    for k in ("packets_delivered", "packets_lost", "bler", "mean_mcs", "harq_retx", "latency_p50_ms", "latency_p99_ms")
)
GROUP_KEYS = ("scenario", "carrier", "controller", "repr", "losses", "scheduler", "link")
SCENARIO_TITLES = (
    ("E2", "E2 additional scatterers"),
    ("E3", "E3 AP handover"),
    ("E4", "E4 carrier shift"),
    ("E5", "E5 representations in the loop"),
    ("E7", "E7 illumination change"),
    ("E8", "E8 mud on the camera"),
)


@dataclass(frozen=True)
class ReportSpec(Spec):
    """Which run directories a report summarizes."""

    runs: Path | None = param(None, "Directory searched recursively for closed-loop runs (metrics.json + config.json).")

    def validate(self) -> "ReportSpec":
        super().validate()
        if self.runs is None:
            raise InputError("runs: a directory of closed-loop runs is required")
        return self


def _group_key(m: dict, cfg: dict) -> tuple:
    """(scenario, carrier, controller, repr, losses, scheduler label) of one run; the label
    names a non-default scheduler, or the adaptation setting under E7/E8."""
    from rfwm.link.scheduling import SchedulerConfig

    default = SchedulerConfig()
    sc = cfg.get("scheduler") or {}
    sched = schedule_label(sc, default) if sc else None
    cruise = (cfg.get("spec") or {}).get("pid_cruise")
    if m["controller"] == "pid" and cruise is not None and cruise != _default_pid_cruise():
        sched = f"cruise {cruise:g} m/s"
    res = cfg.get("resilience") or {}
    if "adapt" in m:  # E7/E8: adaptation on/off (and the VAE's r, E) are separate rows
        sched = "adapt" if m["adapt"] else "no adapt"
        if m["adapt"] and m["scenario"] == "E8":
            sched += f" r={res.get('ratio')} E={res.get('epochs')}"
    link = m.get("link")
    power = (cfg.get("link") or {}).get("power_control", "target") if isinstance(cfg.get("link"), dict) else "target"
    if link == "nr" and power != "target":
        link = f"nr {power}"  # another uplink power rule: its own row
    return (m["scenario"], cfg.get("carrier"), m["controller"], m.get("repr"), m.get("losses", 0), sched, link)


def _default_pid_cruise() -> float:
    from rfwm.experiments.closed_loop import ClosedLoopSpec

    return ClosedLoopSpec.field_default("pid_cruise")


def schedule_label(sc: dict, default=None) -> str | None:
    """The report's name of a run's uplink schedule (config.json's ``scheduler``): None for
    the proposed controller's own (W-JEPA, default skips and margin), else e.g.
    ``periodic k=3``, ``every step``, ``oracle``, ``last-value, skips 0-4``."""
    from rfwm.link.scheduling import SchedulerConfig

    default = default or SchedulerConfig()
    name = sc.get("name", "predictive")
    if name == "periodic":
        return f"periodic k={sc.get('period')}" if sc.get("period") != 1 else "every step"
    if name == "always":
        return "every step"
    parts = [] if name == "predictive" else [name]
    if (sc.get("max_skips"), sc.get("min_skips")) != (default.max_skips, default.min_skips):
        parts.append(f"skips {sc.get('min_skips')}-{sc.get('max_skips')}")
    if sc.get("rule", default.rule) != default.rule:
        parts.append(sc["rule"])
    elif sc.get("margin", default.margin) != default.margin:
        parts.append(f"margin {sc.get('margin'):g}")
    return ", ".join(parts) or None


def collect_runs(runs: Path) -> tuple[list[Path], dict[tuple, list[dict]]]:
    """The ``metrics.json`` files below ``runs`` and the closed-loop ones grouped by
    :func:`_group_key`."""
    files = sorted(Path(runs).rglob("metrics.json"))
    if not files:
        raise InputError(f"{runs}: no metrics.json found below it")
    groups: dict[tuple, list[dict]] = {}
    for f in files:
        try:
            m = json.loads(f.read_text())
            cfg = json.loads((f.parent / "config.json").read_text())
        except (OSError, ValueError) as exc:
            raise InputError(
                f"{f}: unreadable run ({type(exc).__name__}); every run needs metrics.json and config.json"
            ) from None
        if not isinstance(m, dict) or not isinstance(cfg, dict):
            bad = type(m if not isinstance(m, dict) else cfg).__name__
            raise InputError(f"{f}: expected JSON objects in metrics.json and config.json, got a {bad}")
        if "controller" not in m:
            continue
        if "scenario" not in m:
            raise InputError(f"{f}: expected closed-loop metrics with a scenario, got keys {', '.join(sorted(m))}")
        groups.setdefault(_group_key(m, cfg), []).append(m)
    if not groups:
        raise InputError(f"{runs}: no closed-loop metrics.json found")
    return files, groups


def _mean_std(vals):
    v = [x for x in vals if x is not None]
    if not v:
        return None, None, 0
    return float(np.mean(v)), float(np.std(v)), len(v)


def summary_rows(groups: dict[tuple, list[dict]]) -> list[dict]:
    """One row per group: its key, ``runs`` and per metric the mean, ``_std`` and ``_n``
    (runs that have it)."""
    rows = []
    for key, ms in sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0])):
        row = dict(zip(GROUP_KEYS, key)) | {"runs": len(ms)}
        for k in METRIC_KEYS + LINK_METRIC_KEYS:
            mean, std, n = _mean_std([m.get(k) for m in ms])
            row[k], row[k + "_std"], row[k + "_n"] = mean, std, n
        rows.append(row)
    return rows


def _fmt(mean, std, digits=3):
    if mean is None:
        return "—"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _scale(v):
    return None if v is None else 1e3 * v


def _name(r: dict) -> str:
    link = f"{r['link']} link" if r.get("link") not in (None, "nr") else None
    extra = ", ".join(x for x in (r["repr"], r["scheduler"], link) if x)
    return r["controller"] + (f" ({extra})" if extra else "")


def _e1_table(rows: list[dict]) -> list[str]:
    e1 = [r for r in rows if r["scenario"] == "E1" and not r["losses"]]
    if not e1:
        return []
    md = [
        "## E1 overall performance\n\n| controller | runs | completion time (s) | reward | uplink rounds | "
        "uplink energy (mJ) | uplink latency (ms) | downlink latency (ms) | lap completion |\n"
        "|---|---|---|---|---|---|---|---|---|"
    ]
    for r in e1:
        md.append(
            f"| {_name(r)} | {r['runs']} | {_fmt(r['completion_time_s'], r['completion_time_s_std'], 2)} "
            f"(n={r['completion_time_s_n']}) | {_fmt(r['total_reward'], r['total_reward_std'], 1)} | "
            f"{_fmt(r['uplink_rounds'], r['uplink_rounds_std'], 0)} | "
            f"{_fmt(_scale(r['uplink_energy_J']), _scale(r['uplink_energy_J_std']), 3)} | "
            f"{_fmt(r['uplink_latency_ms'], r['uplink_latency_ms_std'], 4)} | "
            f"{_fmt(r['downlink_latency_ms'], r['downlink_latency_ms_std'], 5)} | "
            f"{_fmt(r['lap_completion'], r['lap_completion_std'], 2)} |"
        )
    return md + [""]


def _scenario_tables(rows: list[dict]) -> list[str]:
    md = []
    for sc, title in SCENARIO_TITLES:
        sel = [r for r in rows if r["scenario"] == sc]
        if not sel:
            continue
        md.append(
            f"## {title}\n\n| controller | carrier | runs | lap completion (%) | completion time (s) | "
            "uplink energy (mJ) | reward |\n|---|---|---|---|---|---|---|"
        )
        for r in sel:
            lc = None if r["lap_completion"] is None else 100 * r["lap_completion"]
            lcs = None if r["lap_completion_std"] is None else 100 * r["lap_completion_std"]
            md.append(
                f"| {_name(r)} | {r['carrier'] or 'default'} | {r['runs']} | {_fmt(lc, lcs, 1)} | "
                f"{_fmt(r['completion_time_s'], r['completion_time_s_std'], 2)} | "
                f"{_fmt(_scale(r['uplink_energy_J']), _scale(r['uplink_energy_J_std']), 3)} | "
                f"{_fmt(r['total_reward'], r['total_reward_std'], 1)} |"
            )
        md.append("")
    return md


def _loss_table(rows: list[dict]) -> list[str]:
    e6 = [r for r in rows if r["losses"]]
    if not e6:
        return []
    md = [
        "## E6 consecutive uplink losses\n\n| controller | k | runs | reward | lap completion |\n|---|---|---|---|---|"
    ]
    for r in sorted(e6, key=lambda r: (_name(r), r["losses"])):
        md.append(
            f"| {_name(r)} | {r['losses']} | {r['runs']} | {_fmt(r['total_reward'], r['total_reward_std'], 1)} | "
            f"{_fmt(r['lap_completion'], r['lap_completion_std'], 2)} |"
        )
    return md + [""]


def _link_table(rows: list[dict]) -> list[str]:
    """Per group: packets delivered / lost, TB error rate, mean MCS, HARQ retransmissions and
    latency p50 / p99, uplink then downlink (mean over the group's runs)."""
    nr = [r for r in rows if r.get("uplink_packets_delivered") is not None]
    if not nr:
        return []
    md = [
        "## Link layer (per run, mean over seeds)\n\n| scenario | controller | runs | direction | delivered | lost | "
        "BLER | mean MCS | HARQ retx | latency p50 (ms) | latency p99 (ms) |\n|---|---|---|---|---|---|---|---|---|---|---|"
    ]

    def v(x, digits):
        return "—" if x is None else f"{x:.{digits}f}"

    for r in nr:
        for d in ("uplink", "downlink"):
            md.append(
                f"| {r['scenario']} | {_name(r)} | {r['runs']} | {d} | {v(r[d + '_packets_delivered'], 1)} | "
                f"{v(r[d + '_packets_lost'], 1)} | {v(r[d + '_bler'], 4)} | {v(r[d + '_mean_mcs'], 1)} | "
                f"{v(r[d + '_harq_retx'], 1)} | {v(r[d + '_latency_p50_ms'], 2)} | {v(r[d + '_latency_p99_ms'], 2)} |"
            )
    return md + [""]


def report_markdown(rows: list[dict], n_files: int, runs: Path, extra: list[str] = ()) -> str:
    """The tables of ``report.md`` (``extra``: further sections' lines, appended)."""
    md = [
        f"# Closed-loop report\n\nFrom {n_files} run(s) under `{runs}`; mean ± std over seeds "
        "(completion time over the runs that completed the lap, n given).\n"
    ]
    md += _e1_table(rows) + _scenario_tables(rows) + _loss_table(rows) + _link_table(rows) + list(extra)
    return "\n".join(md)


def _write_tables(rows: list[dict], runs: Path, output: Path) -> None:
    from rfwm.infra.io import atomic_path, save_json

    save_json(output / "summary.json", {"runs": str(runs), "rows": rows})
    cols = list(GROUP_KEYS) + ["runs"] + [c for k in METRIC_KEYS + LINK_METRIC_KEYS for c in (k, k + "_std")]
    with atomic_path(output / "summary.csv") as tmp:
        tmp.write_text(
            ",".join(cols)
            + "\n"
            + "\n".join(",".join("" if r[c] is None else str(r[c]) for c in cols) for r in rows)
            + "\n"
        )


def _write_sidecar(spec: ReportSpec, output: Path, results: dict) -> None:
    from rfwm import __version__
    from rfwm.infra.io import save_json

    save_json(
        output / "report.json",
        {
            "command": "report",
            "rfwm_version": __version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "created_unix": time.time(),
            "params": spec.to_dict(),
            "results": results,
        },
    )


def build_report(spec: ReportSpec, output: Path) -> dict:
    """Write the report of ``spec.runs`` into ``output``; returns ``{"groups": n, "files":
    runs read, "rows": summary rows, "markdown": report.md's text}``."""
    from rfwm.experiments.paper_claims import claim_rows, claims_markdown
    from rfwm.experiments.plots import plot_report
    from rfwm.experiments.schedule_study import plot_schedules, public_rows, schedule_markdown, schedule_rows
    from rfwm.infra.io import atomic_path, save_json

    spec = spec.validate()
    output = Path(output)
    files, groups = collect_runs(spec.runs)
    rows = summary_rows(groups)
    schedules = schedule_rows(groups)
    claims = claim_rows(groups)
    output.mkdir(parents=True, exist_ok=True)
    _write_tables(rows, spec.runs, output)
    md = report_markdown(rows, len(files), spec.runs, schedule_markdown(schedules) + claims_markdown(claims))
    if schedules:
        save_json(output / "schedules.json", {"runs": str(spec.runs), "rows": public_rows(schedules)})
        plot_schedules(schedules, output / "schedules.png")
    if claims:
        save_json(output / "claims.json", {"runs": str(spec.runs), "rows": claims})
    with atomic_path(output / "report.md") as tmp:
        tmp.write_text(md + "\n")
    plot_report(rows, output / "energy_time.png")
    _write_sidecar(spec, output, {"groups": len(rows), "schedule_rows": len(schedules)})
    return {
        "groups": len(rows),
        "files": len(files),
        "rows": rows,
        "schedules": public_rows(schedules),
        "claims": claims,
        "markdown": md,
    }
