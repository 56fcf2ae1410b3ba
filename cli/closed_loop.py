"""``rfwm closed-loop`` and ``rfwm report``: options from
:class:`rfwm.experiments.closed_loop.ClosedLoopSpec` / :class:`rfwm.experiments.report.ReportSpec`,
the run in :mod:`rfwm.experiments`."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from rfwm.cli.common import claim_output, spec_from_options, spec_option, user_errors
from rfwm.experiments.closed_loop import ClosedLoopSpec, run_closed_loop, run_title
from rfwm.experiments.report import ReportSpec, build_report

S = ClosedLoopSpec


class _Bars:
    """tqdm bars on stderr: the run's steps and, when it is ray traced, the channel atlas."""

    def __init__(self, spec: ClosedLoopSpec, enabled: bool = True):
        self.spec, self.enabled, self.steps, self.atlas = spec, enabled, None, None

    def step(self, n: int) -> None:
        from tqdm import tqdm

        if self.atlas is not None:
            self.atlas.close()
            self.atlas = None
        if self.steps is None:
            self.steps = tqdm(
                total=self.spec.max_steps,
                desc=f"closed loop {self.spec.scenario} {self.spec.controller}",
                unit="step",
                file=sys.stderr,
                disable=not self.enabled,
            )
        self.steps.update(n)

    def atlas_built(self, done: int, total: int) -> None:
        from tqdm import tqdm

        if self.atlas is None:
            self.atlas = tqdm(total=total, desc="ray tracing atlas", unit="node", disable=not self.enabled)
        self.atlas.update(done - self.atlas.n)

    def close(self) -> None:
        for bar in (self.atlas, self.steps):
            if bar is not None:
                bar.close()


def _run(spec: ClosedLoopSpec, output: Path, progress: bool = True) -> dict:
    bars = _Bars(spec, progress)
    try:
        return run_closed_loop(spec, output, progress=bars.step, atlas_progress=bars.atlas_built)
    finally:
        bars.close()


@click.command("closed-loop")
@spec_option(S, "scenario")
@spec_option(S, "scene")
@spec_option(S, "carrier")
@spec_option(S, "controller")
@spec_option(S, "repr")
@spec_option(S, "laps")
@spec_option(S, "max_steps")
@spec_option(S, "scheduler")
@spec_option(S, "period")
@spec_option(S, "min_skips")
@spec_option(S, "max_skips")
@spec_option(S, "margin")
@spec_option(S, "rule")
@spec_option(S, "losses")
@spec_option(S, "loss_start")
@spec_option(S, "adapt")
@spec_option(S, "mode")
@spec_option(S, "ratio")
@spec_option(S, "epochs")
@spec_option(S, "onset")
@spec_option(S, "vae")
@spec_option(S, "detector")
@spec_option(S, "cjepa")
@spec_option(S, "wjepa")
@spec_option(S, "pid_cruise")
@spec_option(S, "dqn")
@spec_option(S, "vit")
@spec_option(S, "spacing")
@spec_option(S, "link")
@spec_option(S, "scs")
@spec_option(S, "mcs_table")
@spec_option(S, "bler_target")
@spec_option(S, "power_control")
@spec_option(S, "overlap")
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    default=None,
    help="Run directory; none: runs/<scenario>/<controller>_s<seed> in the working directory.",
)
@spec_option(S, "seed")
@click.option("--force", is_flag=True, help="Overwrite an existing run directory.")
@user_errors
def closed_loop_cmd(output, force, **options):
    """Run the synchronized closed loop: robot, ray-traced channel, remote controller, link.

    The link is the 5G NR link layer by default (--link nr: MCS from link adaptation,
    transport blocks over 0.5 ms slots, Sionna SYS BLER, HARQ, a 35 ms deadline; a packet can
    be late or lost); --link ideal keeps payload / Shannon rate for comparison.

    Writes OUTPUT/metrics.json (completion_time_s, total_reward, uplink_rounds,
    uplink_energy_J, packets delivered / lost, BLER, mean MCS, HARQ retransmissions and
    latency p50 / p99 per direction, lap_completion, ...; under E7/E8 also the detections and
    adaptations), OUTPUT/trace.csv (per step: pose, rho, p, p_hat, reward, action, energy,
    latencies, MCS, BLER, retransmissions, losses, Delta_t), OUTPUT/trajectory.png (path
    coloured by rho), OUTPUT/power.png, OUTPUT/resilience.png (E7/E8: Delta_t, the
    detector statistic, detections, adaptations, reward) and OUTPUT/config.json.

    \b
    Examples:
      rfwm closed-loop --scenario E4                    # -> runs/E4/proposed_s0/
      rfwm closed-loop --scene hall.toml --controller pid   # a user scene -> runs/hall-E1/pid_s0/
      rfwm closed-loop --scenario E1 --controller proposed -o runs/e1/proposed_s0
      rfwm closed-loop --scenario E3 --controller dqn --seed 1 -o runs/e3/dqn_s1
      rfwm closed-loop --scenario E1 --link ideal -o runs/e1/proposed_ideal
      rfwm closed-loop --scheduler periodic --period 3  # -> runs/E1/proposed-periodic3_s0/
      rfwm closed-loop --scheduler oracle --max-skips 4   # the true future p_t, same rule
      rfwm closed-loop --scenario E2 --power-control open-loop --mcs-table 2
      rfwm closed-loop --scenario E4 --carrier 2.6e9 --controller pid -o runs/e4_26/pid_s0
      rfwm closed-loop --scenario E6 --losses 10 -o runs/e6/proposed_k10
      rfwm closed-loop --scenario E6 --losses 10 --controller vit -o runs/e6/vit_k10
      rfwm closed-loop --scenario E7 --adapt -o runs/e7/adapt_s0
      rfwm closed-loop --scenario E8 --ratio 0.5 --epochs 5 -o runs/e8/r05_e5
    """
    from rfwm.experiments.outputs import closed_loop_output, refuse_existing

    spec = spec_from_options(ClosedLoopSpec, options)
    if output is None:
        schedule = None
        if spec.scheduler != "predictive":
            schedule = spec.scheduler + (str(spec.period) if spec.scheduler == "periodic" else "")
        output = closed_loop_output(spec.scenario, spec.controller, spec.seed, spec.scene, schedule)
    refuse_existing(output, force)
    claim_output(output, directory=True)
    m = _run(spec, output)
    done = (
        f"lap in {m['completion_time_s']:.1f} s"
        if m["completion_time_s"]
        else f"{100 * m['lap_completion']:.0f}% of the lap ({m['termination']})"
    )
    extra = ""
    if "resilience" in m:
        r = m["resilience"]
        extra = f"; {r['detections']} detection(s), {r['adaptations']} adaptation(s)"
    click.echo(
        f"{run_title(m)}: {done}; reward {m['total_reward']:.1f}; {m['uplink_rounds']} uplinks, "
        f"{1e3 * m['uplink_energy_J']:.3f} mJ; {m['link']} link: {m['uplink_packets_lost']} uplink / "
        f"{m['downlink_packets_lost']} downlink packets lost; {m['realtime_factor']:.1f}x real time{extra}"
    )
    click.echo(f"wrote {output / 'metrics.json'}")


@click.command("report")
@click.argument("runs", type=click.Path(path_type=Path))
@click.option(
    "-o", "--output", type=click.Path(path_type=Path), default=None, help="Report directory; none: RUNS/report."
)
@click.option("--force", is_flag=True, help="Overwrite an existing report.")
@user_errors
def report_cmd(runs, output, force):
    """Paper-style tables (mean ± std over seeds) and figures from closed-loop run directories.

    Scans RUNS recursively for metrics.json (+ config.json) and groups runs by scenario,
    carrier, controller, representation and forced losses. Writes OUTPUT/report.md (E1
    overall performance; E3 lap completion; E2/E4 completion time and energy; E5
    representations; E6 reward vs consecutive losses), OUTPUT/summary.csv,
    OUTPUT/summary.json and OUTPUT/energy_time.png.

    \b
    Examples:
      rfwm report runs/                 # -> runs/report/report.md
      rfwm report runs/ -o report/
    """
    from rfwm.experiments.outputs import refuse_existing

    output = Path(runs) / "report" if output is None else output
    claim_output(output, directory=True)
    refuse_existing(output / "report.md", force)
    r = build_report(spec_from_options(ReportSpec, {"runs": runs}), output)
    click.echo(r["markdown"])
    click.echo(f"wrote {output / 'report.md'}")
