"""The paper's E1 claims (its Table "overall performance") checked against rfwm's runs.

Each claim orders the proposed controller against the DQN and PID baselines on one metric.
From the runs of each controller on E1 (the report's groups, NR link, proposed with its own
W-JEPA schedule) the claim is marked from the 95 % intervals of the means
(:func:`rfwm.experiments.intervals.mean_interval`):

* ``held``: the proposed controller's interval lies entirely on the claimed side of every
  baseline's;
* ``refuted``: some baseline's interval lies entirely on the other side;
* ``inconclusive``: otherwise (intervals overlap), or a controller has fewer than 2 runs.

Example::

    files, groups = collect_runs(Path("runs/schedules"))
    for row in claim_rows(groups):
        print(row["claim"], row["mark"])
"""

from __future__ import annotations

from rfwm.experiments.intervals import mean_interval

#: the paper's E1 table: metric -> (better is "low" or "high", {controller: paper's mean})
PAPER_E1 = {
    "completion_time_s": ("low", {"proposed": 57.1, "dqn": 58.6, "pid": 77.3}),
    "total_reward": ("high", {"proposed": 775.4, "dqn": 770.8, "pid": 716.1}),
    "uplink_latency_ms": ("low", {"proposed": 0.48, "dqn": 0.86, "pid": 2.63}),
    "uplink_energy_J": ("low", {"proposed": 4.74, "dqn": 9.21, "pid": 11.19}),
}
CLAIM_TEXT = {
    "completion_time_s": "E1: the proposed controller completes the lap fastest",
    "total_reward": "E1: the proposed controller earns the highest reward",
    "uplink_latency_ms": "E1: the proposed controller has the lowest uplink latency",
    "uplink_energy_J": "E1: the proposed controller spends the least uplink energy",
}
CONTROLLERS = ("proposed", "dqn", "pid")


def _e1_runs(groups: dict[tuple, list[dict]]) -> dict[str, list[dict]]:
    """E1 runs (NR link, no forced losses) of each compared controller, its default setting."""
    out: dict[str, list[dict]] = {}
    for (scenario, carrier, controller, repr_, losses, sched, link), ms in groups.items():
        if scenario != "E1" or losses or link != "nr" or sched is not None or controller not in CONTROLLERS:
            continue
        if controller == "proposed" and repr_ != "csi":
            continue
        out[controller] = ms
    return out


def _mark(better: str, mine: tuple, others: list[tuple]) -> str:
    _, lo, hi = mine
    if lo is None or any(o[1] is None for o in others):
        return "inconclusive"
    if better == "low":
        if all(hi < o[1] for o in others):
            return "held"
        if any(o[2] < lo for o in others):
            return "refuted"
    else:
        if all(lo > o[2] for o in others):
            return "held"
        if any(o[1] > hi for o in others):
            return "refuted"
    return "inconclusive"


def claim_rows(groups: dict[tuple, list[dict]]) -> list[dict]:
    """One row per claim with the paper's and rfwm's means (and intervals) per controller;
    empty unless every compared controller has E1 runs."""
    runs = _e1_runs(groups)
    if set(runs) != set(CONTROLLERS):
        return []
    rows = []
    for metric, (better, paper) in PAPER_E1.items():
        stats = {c: mean_interval([m.get(metric) for m in runs[c]]) for c in CONTROLLERS}
        mark = _mark(better, stats["proposed"], [stats[c] for c in CONTROLLERS if c != "proposed"])
        rows.append(
            {
                "claim": CLAIM_TEXT[metric],
                "metric": metric,
                "paper": paper,
                "rfwm": {c: list(stats[c]) for c in CONTROLLERS},
                "runs": {c: len(runs[c]) for c in CONTROLLERS},
                "mark": mark,
            }
        )
    return rows


def claims_markdown(rows: list[dict]) -> list[str]:
    """The report's section (empty without rows)."""
    if not rows:
        return []
    scale = {
        "uplink_energy_J": (1e3, "mJ"),
        "completion_time_s": (1, "s"),
        "total_reward": (1, ""),
        "uplink_latency_ms": (1, "ms"),
    }
    md = [
        "## The paper's E1 claims\n\n"
        "The paper's values beside rfwm's (mean [95 % interval] over the runs; the proposed controller with "
        "its own W-JEPA schedule, PID at its default cruise speed). The paper reports energy in J over its "
        "lap; rfwm's is in mJ on its NR link, so only the order is compared.\n",
        "| claim | paper: proposed / DQN / PID | rfwm: proposed | rfwm: DQN | rfwm: PID | mark |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        k, unit = scale[r["metric"]]
        p = r["paper"]

        def cell(c, r=r, k=k):
            mean, lo, hi = r["rfwm"][c]
            if mean is None:
                return "—"
            return f"{k * mean:.3g}" + ("" if lo is None else f" [{k * lo:.3g}, {k * hi:.3g}]")

        md.append(
            f"| {r['claim']} | {p['proposed']:g} / {p['dqn']:g} / {p['pid']:g} | {cell('proposed')} {unit} | "
            f"{cell('dqn')} {unit} | {cell('pid')} {unit} | {r['mark']} |"
        )
    return md + [""]
