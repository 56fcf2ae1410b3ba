"""The paper's claims (its E1 table "overall performance" and its robustness results on E2,
E3 and E4) checked against rfwm's runs.

Each claim orders the proposed controller against the DQN and PID baselines on one metric in
one scenario. From the runs of each controller there (the report's groups, NR link, default
carrier, proposed with its own W-JEPA schedule) the claim is marked from the 95 % intervals of
the means (:func:`rfwm.experiments.intervals.mean_interval`):

* ``held``: the proposed controller's interval lies entirely on the claimed side of every
  baseline's;
* ``refuted``: some baseline's interval lies entirely on the other side, or every run of the
  three controllers has the same value (the claimed difference does not exist);
* ``inconclusive``: otherwise (intervals overlap), or a controller has fewer than 2 runs.

Example::

    files, groups = collect_runs(Path("runs/schedules"))
    for row in claim_rows(groups):
        print(row["claim"], row["mark"])
"""

from __future__ import annotations

from dataclasses import dataclass

from rfwm.experiments.intervals import mean_interval


@dataclass(frozen=True)
class Claim:
    """One claim: in ``scenario``, the proposed controller is better (``better``: "low" or
    "high") than DQN and PID on ``metric``; ``paper``: the paper's means per controller,
    in the report's units (None where the paper gives only a figure)."""

    scenario: str
    metric: str
    better: str
    text: str
    paper: dict | None = None


CLAIMS = (
    Claim(
        "E1",
        "completion_time_s",
        "low",
        "E1: the proposed controller completes the lap fastest",
        {"proposed": 57.1, "dqn": 58.6, "pid": 77.3},
    ),
    Claim(
        "E1",
        "total_reward",
        "high",
        "E1: the proposed controller earns the highest reward",
        {"proposed": 775.4, "dqn": 770.8, "pid": 716.1},
    ),
    Claim(
        "E1",
        "uplink_latency_ms",
        "low",
        "E1: the proposed controller has the lowest uplink latency",
        {"proposed": 0.48, "dqn": 0.86, "pid": 2.63},
    ),
    Claim(
        "E1",
        "uplink_energy_J",
        "low",
        "E1: the proposed controller spends the least uplink energy",
        {"proposed": 4.74, "dqn": 9.21, "pid": 11.19},
    ),
    Claim("E2", "uplink_energy_J", "low", "E2 (scatterers): the proposed controller spends the least uplink energy"),
    Claim(
        "E3",
        "lap_completion",
        "high",
        "E3 (handover): the proposed controller completes more of the lap",
        {"proposed": 100, "dqn": 56.48, "pid": 58.99},
    ),
    Claim("E3", "uplink_energy_J", "low", "E3 (handover): the proposed controller spends the least uplink energy"),
    Claim("E4", "uplink_energy_J", "low", "E4 (1.9 GHz): the proposed controller spends the least uplink energy"),
)
CONTROLLERS = ("proposed", "dqn", "pid")


def _scenario_runs(groups: dict[tuple, list[dict]], where: str) -> dict[str, list[dict]]:
    """Runs in scenario ``where`` (default carrier, NR link, no forced losses) of each compared
    controller, its default setting."""
    out: dict[str, list[dict]] = {}
    for (scenario, carrier, controller, repr_, losses, sched, link), ms in groups.items():
        if scenario != where or carrier is not None or losses or link != "nr" or sched is not None:
            continue
        if controller not in CONTROLLERS:
            continue
        if controller == "proposed" and repr_ != "csi":
            continue
        out[controller] = ms
    return out


def _mark(better: str, mine: tuple, others: list[tuple], values: list) -> str:
    _, lo, hi = mine
    if len({v for v in values if v is not None}) == 1 and None not in values:
        return "refuted"  # one value for every run: nothing to order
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
    a scenario's claims are left out unless every compared controller has runs there."""
    rows = []
    for claim in CLAIMS:
        runs = _scenario_runs(groups, claim.scenario)
        if set(runs) != set(CONTROLLERS):
            continue
        values = {c: [m.get(claim.metric) for m in runs[c]] for c in CONTROLLERS}
        stats = {c: mean_interval(values[c]) for c in CONTROLLERS}
        others = [stats[c] for c in CONTROLLERS if c != "proposed"]
        mark = _mark(claim.better, stats["proposed"], others, [v for c in CONTROLLERS for v in values[c]])
        rows.append(
            {
                "claim": claim.text,
                "scenario": claim.scenario,
                "metric": claim.metric,
                "paper": claim.paper,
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
        "lap_completion": (100, "%"),
    }
    md = [
        "## The paper's claims\n\n"
        "The paper's values beside rfwm's (mean [95 % interval] over the runs; the proposed controller with "
        "its own W-JEPA schedule, PID at its default cruise speed). The paper reports energy in J over its "
        "lap; rfwm's is in mJ on its NR link, so only the order is compared. '—': the paper shows only a "
        "figure.\n",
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
            f"| {r['claim']} | {'—' if p is None else ' / '.join(f'{p[c]:g}' for c in CONTROLLERS)} | "
            f"{cell('proposed')} {unit} | "
            f"{cell('dqn')} {unit} | {cell('pid')} {unit} | {r['mark']} |"
        )
    return md + [""]
