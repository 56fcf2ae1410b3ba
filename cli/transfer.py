"""``rfwm transfer-study``: environment steps to a first lap with and without CarRacing pretraining."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import click

from rfwm.infra.errors import InputError

from rfwm.cli.common import parse_int_list, seed_option, user_errors, write_sidecar

DEFAULT_PRETRAINED = Path(__file__).resolve().parent.parent / "models" / "cjepa_carracing.pt"


def _arm_command(arm: str, seed: int, out: Path, data: Path, pretrained: Path, updates: int, collect_every: int,
                 threads: int, spacing, max_steps: int) -> list[str]:
    cmd = [sys.executable, "-m", "rfwm.cli.main", "train-cjepa", "--scenario", "E1", "--data", str(data), "-o", str(out),
           "--updates", str(updates), "--collect-every", str(collect_every), "--checkpoint-every", str(collect_every),
           "--max-steps", str(max_steps), "--stop-at-lap", "--seed", str(seed), "--threads", str(threads)]
    if spacing is not None:
        cmd += ["--spacing", str(spacing)]
    if arm == "pretrained":
        cmd += ["--init", str(pretrained)]
    return cmd


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from rfwm.infra.io import save_figure
    seeds = sorted({r["seed"] for r in rows})
    fig, ax = plt.subplots(figsize=(6, 3.6))
    width = 0.38
    for i, arm in enumerate(("scratch", "pretrained")):
        ys = []
        for s in seeds:
            r = next((r for r in rows if r["seed"] == s and r["arm"] == arm), None)
            ys.append(np.nan if r is None or r["env_steps_to_lap"] is None else r["env_steps_to_lap"])
        ax.bar(np.arange(len(seeds)) + (i - 0.5) * width, ys, width,
               label="from scratch" if arm == "scratch" else "CarRacing-pretrained")
    ax.set_xticks(np.arange(len(seeds)), [f"seed {s}" for s in seeds])
    ax.set_ylabel("PyBullet env steps to the first lap")
    ax.set_title("C-JEPA fine-tuning in PyBullet (E1)")
    ax.legend()
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


@click.command("transfer-study")
@click.option("--data", type=click.Path(path_type=Path), required=True,
              help="PyBullet episodes from `rfwm collect` that both arms start from.")
@click.option("--pretrained", type=click.Path(path_type=Path), default=DEFAULT_PRETRAINED, show_default=True,
              help="C-JEPA pretrained in CarRacing (`rfwm train-cjepa --env carracing`).")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output directory.")
@click.option("--seeds", default="0,1,2", show_default=True, help="Training seeds (comma list).")
@click.option("--updates", type=int, default=1000, show_default=True, help="Update budget per arm and seed.")
@click.option("--collect-every", type=int, default=50, show_default=True,
              help="Policy episode (and lap check) every N updates.")
@click.option("--max-steps", type=int, default=3000, show_default=True, help="Step limit of the policy's episodes.")
@click.option("--threads", type=int, default=2, show_default=True, help="torch CPU threads per run.")
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@seed_option
@user_errors
def transfer_study_cmd(data, pretrained, output, seeds, updates, collect_every, max_steps, threads, spacing, seed):
    """Steps to a completed lap with and without CarRacing pretraining (paper Sec. III-F).

    For every seed, fine-tunes C-JEPA in the PyBullet world (E1) from the same episodes
    twice: from a fresh network and from the CarRacing-pretrained one (same network, the
    observation transform T_theta makes the images alike). Each run is `rfwm train-cjepa
    --stop-at-lap`: every --collect-every updates the current policy drives one episode,
    and the run stops at the first completed lap. The measure is the PyBullet env steps
    used until then (the given episodes + the policy's episodes). Writes OUTPUT/transfer.json
    (config, per-run rows and the summary),
    transfer.csv, transfer.png and one run directory per arm and seed; finished runs are
    kept on a re-run (resume).

    \b
    Example:
      rfwm collect --scenario E1 --controller pid-eps --episodes 2 -o data/e1_few --seed 900
      rfwm transfer-study --data data/e1_few -o runs/transfer --seeds 0,1,2
    """
    from rfwm.infra.io import atomic_path

    seed_list = parse_int_list(seeds, "--seeds")
    if updates < 1 or collect_every < 1 or max_steps < 1:
        raise InputError(f"--updates, --collect-every and --max-steps must be >= 1, got {updates}, {collect_every}, "
                         f"{max_steps}")
    if not pretrained.exists():
        raise InputError(f"{pretrained}: no pretrained model (train one with `rfwm train-cjepa --env carracing`)")
    if not list(Path(data).glob("episode_*.npz")):
        raise InputError(f"{data}: no episode_*.npz files (write them with `rfwm collect`)")
    output.mkdir(parents=True, exist_ok=True)
    rows = []
    runs = [(s, arm) for s in seed_list for arm in ("scratch", "pretrained")]
    for i, (s, arm) in enumerate(runs):
        out = output / f"{arm}_s{s}" / "cjepa.pt"
        side = out.with_suffix(".json")
        want = {"updates": updates, "collect_every": collect_every, "max_steps": max_steps, "seed": s}
        done = side.exists() and all(json.loads(side.read_text()).get("params", {}).get(k) == v for k, v in want.items())
        if not done:
            out.parent.mkdir(parents=True, exist_ok=True)
            click.echo(f"[{i + 1}/{len(runs)}] {arm}, seed {s}", err=True)
            t0 = time.perf_counter()
            log = out.parent / "train.log"
            cmd = _arm_command(arm, s, out, data, pretrained, updates, collect_every, threads, spacing, max_steps)
            if out.with_suffix(".ckpt.pt").exists():
                cmd.append("--resume")                  # an interrupted run continues from its checkpoint
            with open(log, "w") as fh:
                rc = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=Path(__file__).resolve().parent.parent)
            if rc != 0:
                raise InputError(f"{arm} seed {s}: train-cjepa failed (exit {rc}); see {log}")
            click.echo(f"  {time.perf_counter() - t0:.0f} s", err=True)
        res = json.loads(side.read_text())["results"]
        lap = res["steps_to_lap"]
        rows.append({"seed": s, "arm": arm, "env_steps_to_lap": None if lap is None else lap["env_steps"],
                     "updates_to_lap": None if lap is None else lap["update"],
                     "policy_episodes": len(res["policy_episodes"]), "data_env_steps": res["data_env_steps"],
                     "seconds": res["seconds_this_run"]})
        r = rows[-1]
        click.echo(f"{arm:10s} seed {s}: " + (f"lap after {r['updates_to_lap']} updates, {r['env_steps_to_lap']} env steps"
                                              if lap else f"no lap within {updates} updates"))
    summary = {}
    for arm in ("scratch", "pretrained"):
        got = [r["env_steps_to_lap"] for r in rows if r["arm"] == arm]
        reached = [g for g in got if g is not None]
        summary[arm] = {"runs": len(got), "lapped": len(reached),
                        "mean_env_steps_to_lap": (sum(reached) / len(reached)) if reached else None}
    with atomic_path(output / "transfer.csv") as tmp:
        keys = list(rows[0])
        tmp.write_text(",".join(keys) + "\n" + "\n".join(",".join("" if r[k] is None else str(r[k]) for k in keys)
                                                      for r in rows) + "\n")
    _plot(rows, output / "transfer.png")
    write_sidecar(output / "transfer", "transfer-study",
                  {"data": str(data), "pretrained": str(pretrained), "seeds": list(seed_list), "updates": updates,
                   "collect_every": collect_every, "max_steps": max_steps, "threads": threads, "spacing": spacing,
                   "seed": seed},
                  {"summary": summary, "rows": rows})
    click.echo(json.dumps(summary))
