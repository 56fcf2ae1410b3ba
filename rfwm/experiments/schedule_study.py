"""Uplink schedules against the fixed-period curve: the question the study answers.

Fixed periods (transmit every k-th step, k = 1, 2, ..) trace a curve of uplink energy
against completion time. A schedule earns its forecast only by lying clearly below that
curve. For each scenario (and carrier and link) with both a fixed-period curve and
always-transmit runs, :func:`schedule_rows` gives per schedule, over the seeds it ran on:

* laps completed (share), completion time and uplink energy as means with 95 % bootstrap
  intervals (:mod:`rfwm.experiments.intervals`), and the time relative to always-transmit;
* ``within_time``: every lap completed and mean time within :data:`TIME_TOLERANCE` of
  always-transmit's;
* the energy saved against the best fixed period that is itself within time (the
  cheapest such k; always-transmit is k = 1), against the cheapest fixed period that
  completes every lap whatever its time (how much of the saving the time tolerance decides),
  and against the last-value forecast with the same rule settings, each paired over the
  seeds both ran, with its interval;
* ``goal``: ``held`` when the schedule is within time and the interval's low end of that
  saving is >= :data:`GOAL_SAVING`, ``refuted`` when the high end is below it (or the
  schedule misses the time), else ``inconclusive``.

Example::

    files, groups = collect_runs(Path("runs/schedules"))
    for row in schedule_rows(groups):
        print(row["scenario"], row["schedule"], row["saving_vs_periodic"], row["goal"])
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rfwm.experiments.intervals import mean_interval, paired_saving

TIME_TOLERANCE = 0.02  # completion time within 2 % of always-transmit
GOAL_SAVING = 0.25  # >= 25 % less uplink energy than the best fixed period within time
RULE_ORDER = ("predictive", "last-value", "linear-ar", "oracle")


def _schedule_of(key: tuple) -> tuple[str, int | None] | None:
    """(schedule name, period) of a report group key, None for runs outside the study."""
    scenario, carrier, controller, repr_, losses, sched, link = key
    if losses:
        return None
    if controller == "always" and sched is None:
        return "always", 1
    if controller != "proposed":
        return None
    if sched is None:
        return f"predictive ({repr_})", None
    if sched == "every step":
        return "periodic k=1", 1
    if sched.startswith("periodic k="):
        return sched, int(sched.split("=")[1])
    if sched.split(",")[0] in RULE_ORDER:
        return sched, None
    return f"predictive ({repr_}), {sched}", None  # W-JEPA's rule with other skips or margin


def _variant(name: str) -> str:
    """The skips and margin of a rule schedule's name (e.g. ``skips 0-4``), or '': what its
    last-value counterpart shares with it (the renewal form never uplinks early on a
    last-value forecast, so it has the same last-value run as the margin form)."""
    parts = name.split(", ")[1:]
    return ", ".join(x for x in parts if x != "renewal")


def _by_seed(ms: list[dict]) -> dict[int, dict]:
    return {int(m["seed"]): m for m in ms}


def _energy_mj(m: dict) -> float:
    return 1e3 * float(m["uplink_energy_J"])


def schedule_rows(groups: dict[tuple, list[dict]]) -> list[dict]:
    """The study's rows (see the module docstring), scenario by scenario: always-transmit,
    the fixed periods by k, then the forecast schedules."""
    worlds: dict[tuple, dict[str, tuple[int | None, list[dict]]]] = {}
    for key, ms in groups.items():
        sched = _schedule_of(key)
        if sched is None:
            continue
        scenario, carrier, _, _, _, _, link = key
        worlds.setdefault((scenario, carrier, link), {})[sched[0]] = (sched[1], ms)
    rows = []
    for (scenario, carrier, link), schedules in sorted(worlds.items(), key=lambda kv: tuple(map(str, kv[0]))):
        ref = schedules.get("always") or schedules.get("periodic k=1")
        periodic = {n: v for n, v in schedules.items() if v[0] is not None and n != "always"}
        if ref is None or not periodic:
            continue
        ref_time = mean_interval([m["completion_time_s"] for m in ref[1]])[0]
        block = [_row(scenario, carrier, link, name, k, ms, ref_time) for name, (k, ms) in schedules.items()]
        # the curve's points within time; always-transmit is its k = 1
        eligible = [r for r in block if r["period"] is not None and r["within_time"]]
        best = min(eligible, key=lambda r: r["energy_mJ"]) if eligible else None
        completing = [r for r in block if r["period"] is not None and r["laps_completed"] == 1.0]
        cheapest = min(completing, key=lambda r: r["energy_mJ"]) if completing else None
        last_value = {_variant(r["schedule"]): r for r in block if r["schedule"].split(",")[0] == "last-value"}
        for r in block:
            _compare(r, best, last_value.get(_variant(r["schedule"])), cheapest)
        rows += sorted(block, key=_order)
    return rows


def _order(r: dict) -> tuple:
    if r["schedule"] == "always":
        return (0, 0, "")
    if r["period"] is not None:
        return (1, r["period"], "")
    base = r["schedule"].split(",")[0].split(" (")[0]
    return (2, RULE_ORDER.index(base) if base in RULE_ORDER else len(RULE_ORDER), r["schedule"])


def _row(scenario, carrier, link, name, k, ms, ref_time) -> dict:
    times = [m["completion_time_s"] for m in ms]
    laps = float(np.mean([m["completion_time_s"] is not None for m in ms]))
    t, t_lo, t_hi = mean_interval(times)
    e, e_lo, e_hi = mean_interval([_energy_mj(m) for m in ms])
    within = laps == 1.0 and t is not None and ref_time is not None and t <= (1 + TIME_TOLERANCE) * ref_time
    return {
        "scenario": scenario,
        "carrier": carrier,
        "link": link,
        "schedule": name,
        "period": k,
        "runs": len(ms),
        "seeds": sorted(int(m["seed"]) for m in ms),
        "laps_completed": laps,
        "completion_time_s": t,
        "completion_time_lo": t_lo,
        "completion_time_hi": t_hi,
        "time_vs_always": None if t is None or not ref_time else t / ref_time - 1.0,
        "energy_mJ": e,
        "energy_lo": e_lo,
        "energy_hi": e_hi,
        "uplink_rounds": float(np.mean([m["uplink_rounds"] for m in ms])),
        "within_time": bool(within),
        "_runs": ms,
    }


def _paired(r: dict, other: dict) -> tuple:
    """(saving, low, high) of ``r``'s energy against ``other``'s over their common seeds."""
    mine, theirs = _by_seed(r["_runs"]), _by_seed(other["_runs"])
    seeds = sorted(set(mine) & set(theirs))
    if not seeds:
        return None, None, None
    return paired_saving([_energy_mj(mine[i]) for i in seeds], [_energy_mj(theirs[i]) for i in seeds])


def _compare(r: dict, best: dict | None, last_value: dict | None, cheapest: dict | None = None) -> None:
    """The paired savings against the best fixed period within time, against the cheapest
    fixed period that completes every lap and against the last-value forecast with the same
    rule settings, and the goal mark."""
    r["best_periodic"] = None if best is None else best["schedule"]
    r["cheapest_periodic"] = None if cheapest is None else cheapest["schedule"]
    r["saving_vs_periodic"] = r["saving_lo"] = r["saving_hi"] = None
    r["saving_vs_cheapest"] = r["saving_ch_lo"] = r["saving_ch_hi"] = None
    r["saving_vs_last_value"] = r["saving_lv_lo"] = r["saving_lv_hi"] = None
    r["goal"] = None
    if r["period"] is not None or r["schedule"] == "always":
        return
    if last_value is not None and last_value is not r:
        r["saving_vs_last_value"], r["saving_lv_lo"], r["saving_lv_hi"] = _paired(r, last_value)
    if cheapest is not None:
        r["saving_vs_cheapest"], r["saving_ch_lo"], r["saving_ch_hi"] = _paired(r, cheapest)
    if best is None:
        return
    s, lo, hi = _paired(r, best)
    if s is None:
        return
    r["saving_vs_periodic"], r["saving_lo"], r["saving_hi"] = s, lo, hi
    if not r["within_time"] or (hi is not None and hi < GOAL_SAVING):
        r["goal"] = "refuted"
    elif lo is not None and lo >= GOAL_SAVING:
        r["goal"] = "held"
    else:
        r["goal"] = "inconclusive"


def _ci(mean, lo, hi, digits: int, scale: float = 1.0) -> str:
    if mean is None:
        return "—"
    if lo is None:
        return f"{scale * mean:.{digits}f}"
    return f"{scale * mean:.{digits}f} [{scale * lo:.{digits}f}, {scale * hi:.{digits}f}]"


def _pct(mean, lo, hi) -> str:
    return "—" if mean is None else _ci(mean, lo, hi, 1, 100) + " %"


def schedule_markdown(rows: list[dict]) -> list[str]:
    """The report's section: one table per scenario (empty without a study)."""
    if not rows:
        return []
    md = [
        "## Uplink schedules against the fixed-period curve\n\n"
        "Same C-JEPA and the same imagination while skipping; only the uplink schedule differs. "
        "Means over seeds with 95 % bootstrap intervals; the saving is paired over the seeds both ran. "
        f"Goal: within {100 * TIME_TOLERANCE:.0f} % of always-transmit's time with every lap completed, and "
        f">= {100 * GOAL_SAVING:.0f} % less uplink energy than the best fixed period that is also within time.\n"
    ]
    worlds = []
    for r in rows:
        w = (r["scenario"], r["carrier"], r["link"])
        if w not in worlds:
            worlds.append(w)
    for w in worlds:
        sel = [r for r in rows if (r["scenario"], r["carrier"], r["link"]) == w]
        best, cheapest = sel[0]["best_periodic"], sel[0]["cheapest_periodic"]
        title = f"### {w[0]}" + (f" at {w[1]:g} Hz" if w[1] else "") + f", {w[2]} link"
        md += [
            title + f" (best fixed period within time: {best or 'none'}; "
            f"cheapest completing every lap: {cheapest or 'none'})\n",
            "| schedule | runs | laps | completion time (s) | vs always | uplink energy (mJ) | uplinks | "
            "saving vs best period | saving vs cheapest completing period | saving vs last-value | goal |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in sel:
            tv = "—" if r["time_vs_always"] is None else f"{100 * r['time_vs_always']:+.1f} %"
            md.append(
                f"| {r['schedule']} | {r['runs']} | {100 * r['laps_completed']:.0f} % | "
                f"{_ci(r['completion_time_s'], r['completion_time_lo'], r['completion_time_hi'], 2)} | {tv} | "
                f"{_ci(r['energy_mJ'], r['energy_lo'], r['energy_hi'], 3)} | {r['uplink_rounds']:.0f} | "
                f"{_pct(r['saving_vs_periodic'], r['saving_lo'], r['saving_hi'])} | "
                f"{_pct(r['saving_vs_cheapest'], r['saving_ch_lo'], r['saving_ch_hi'])} | "
                f"{_pct(r['saving_vs_last_value'], r['saving_lv_lo'], r['saving_lv_hi'])} | {r['goal'] or '—'} |"
            )
        md.append("")
    return md


def public_rows(rows: list[dict]) -> list[dict]:
    """The rows without their runs (for JSON/CSV)."""
    return [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]


def plot_schedules(rows: list[dict], path: Path) -> None:
    """Energy against completion time per scenario: the fixed-period curve (k labelled) and
    every other schedule, with their 95 % intervals."""
    from rfwm.experiments.plots import _pyplot
    from rfwm.infra.io import save_figure

    plt = _pyplot()
    worlds = sorted({(r["scenario"], r["carrier"], r["link"]) for r in rows}, key=lambda w: tuple(map(str, w)))
    if not worlds:
        return
    fig, axes = plt.subplots(1, len(worlds), figsize=(5.5 * len(worlds), 4.2), squeeze=False)
    for ax, w in zip(axes[0], worlds):
        sel = [r for r in rows if (r["scenario"], r["carrier"], r["link"]) == w and r["completion_time_s"] is not None]
        per = sorted(
            (r for r in sel if r["period"] is not None and r["schedule"] != "always"), key=lambda r: r["period"]
        )
        if per:
            ax.plot(
                [r["completion_time_s"] for r in per],
                [r["energy_mJ"] for r in per],
                "-o",
                color="0.5",
                label="fixed period",
            )
            for r in per:
                ax.annotate(
                    f"k={r['period']}",
                    (r["completion_time_s"], r["energy_mJ"]),
                    fontsize=7,
                    xytext=(3, 3),
                    textcoords="offset points",
                )
        for r in sel:
            if r["period"] is not None:
                continue
            xerr = (
                None
                if r["completion_time_lo"] is None
                else [
                    [r["completion_time_s"] - r["completion_time_lo"]],
                    [r["completion_time_hi"] - r["completion_time_s"]],
                ]
            )
            yerr = (
                None
                if r["energy_lo"] is None
                else [[r["energy_mJ"] - r["energy_lo"]], [r["energy_hi"] - r["energy_mJ"]]]
            )
            ax.errorbar(
                r["completion_time_s"], r["energy_mJ"], xerr=xerr, yerr=yerr, fmt="s", capsize=3, label=r["schedule"]
            )
        ax.set_xlabel("completion time (s)")
        ax.set_ylabel("uplink energy (mJ)")
        ax.set_title(f"{w[0]}, {w[2]} link" + (f", {w[1]:g} Hz" if w[1] else ""))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no completed laps", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
