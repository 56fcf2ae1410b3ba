"""``rfwm train-vit``: the ViT-token predictive baseline of E6."""
from __future__ import annotations

import time
from pathlib import Path

import click
import numpy as np

from rfwm.infra.errors import InputError

from rfwm.cli.common import check_output_path, seed_option, user_errors, write_history_csv, write_sidecar


@click.command("train-vit")
@click.option("--data", "data_dirs", type=click.Path(path_type=Path), multiple=True, required=True,
              help="Episode directories from `rfwm collect --controller pid-eps` (repeatable).")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Trained model .pt.")
@click.option("--updates", type=int, default=1500, show_default=True)
@click.option("--batch", type=int, default=16, show_default=True)
@click.option("--lr", type=float, default=3e-4, show_default=True)
@click.option("--checkpoint-every", type=int, default=250, show_default=True)
@click.option("--threads", type=int, default=2, show_default=True)
@click.option("--resume", is_flag=True, help="Continue from OUTPUT's checkpoint (OUTPUT with .ckpt.pt).")
@seed_option
@user_errors
def train_vit_cmd(data_dirs, output, updates, batch, lr, checkpoint_every, threads, resume, seed):
    """Train the ViT-token baseline: BC of the PID teacher on tokens and predicted tokens,
    plus next-token prediction.

    Writes OUTPUT, OUTPUT.ckpt.pt (every --checkpoint-every updates; --resume), OUTPUT.json,
    OUTPUT_metrics.csv and OUTPUT_curves.png.

    \b
    Example:
      rfwm collect --scenario E1 --controller pid-eps --episodes 8 -o data/e1_vit_eps --seed 300
      rfwm train-vit --data data/e1_vit_eps -o models/vit_e1.pt --updates 1500 --seed 0
    """
    import torch
    from tqdm import tqdm

    from rfwm.infra.checkpoints import load_checkpoint, save_checkpoint
    from rfwm.cjepa.replay import load_episode_file
    from rfwm.baselines.vit import ViTBaseline, ViTConfig, load_vit, sample_batch, transitions, vit_loss, vit_state

    check_output_path(output, (".pt",))
    if updates < 1 or batch < 1 or threads < 1 or checkpoint_every < 1 or not lr > 0:
        raise InputError(f"--updates, --batch, --threads, --checkpoint-every must be >= 1 and --lr > 0, "
                         f"got {updates}, {batch}, {threads}, {checkpoint_every}, {lr}")
    torch.set_num_threads(threads)
    files = [f for d in data_dirs for f in sorted(Path(d).glob("episode_*.npz"))]
    if not files:
        raise InputError(f"{', '.join(map(str, data_dirs))}: no episode_*.npz files (run rfwm collect)")
    episodes = [load_episode_file(f) for f in files]
    try:
        ep_idx, t_idx = transitions(episodes)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    torch.manual_seed(seed)
    model = ViTBaseline(ViTConfig())
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    rng = np.random.default_rng(seed)
    ckpt = Path(str(output.with_suffix("")) + ".ckpt.pt")
    history, step, spent = [], 0, 0.0
    if resume:
        st = load_checkpoint(ckpt, "rfwm-vit-train/1")
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["optimizer"])
        step, history, spent = int(st["step"]), list(st["history"]), float(st["train_s"])
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
    model.train()
    sums, n = {}, 0
    t0 = time.perf_counter()
    with tqdm(total=updates, initial=step, desc="train-vit", unit="update") as bar:
        while step < updates:
            loss, parts = vit_loss(model, *sample_batch(episodes, ep_idx, t_idx, rng, batch))
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            step += 1
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
            bar.update(1)
            if step % 50 == 0 or step == updates:
                history.append({"update": step} | {k: v / n for k, v in sums.items()})
                bar.set_postfix(loss=f"{history[-1]['loss']:.3f}", acc=f"{history[-1]['accuracy']:.2f}")
                sums, n = {}, 0
            if step % checkpoint_every == 0 or step == updates:
                save_checkpoint(ckpt, {"format": "rfwm-vit-train/1", "model": model.state_dict(),
                                       "optimizer": opt.state_dict(), "step": step, "history": history,
                                       "train_s": spent + time.perf_counter() - t0, "rng": rng.bit_generator.state,
                                       "torch_rng": torch.get_rng_state()})
    wall = spent + time.perf_counter() - t0
    meta = {"data": [str(d) for d in data_dirs], "episodes": len(episodes), "transitions": int(len(ep_idx)),
            "updates": updates, "batch": batch, "lr": lr, "seed": seed, "train_s": wall,
            "final": history[-1] if history else None}
    output.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(output, vit_state(model.eval(), meta))
    load_vit(output)                                    # the file round-trips (weights_only)
    write_sidecar(output, "train-vit", {"data": meta["data"], "updates": updates, "batch": batch, "lr": lr,
                                        "threads": threads, "seed": seed, "config": model.cfg.to_dict()}, meta)
    if history:
        stem = output.with_suffix("")
        write_history_csv(history, Path(f"{stem}_metrics.csv"))
        _plot(history, Path(f"{stem}_curves.png"))
    click.echo(f"wrote {output}: {updates} updates in {wall:.0f} s, "
               f"teacher accuracy {history[-1]['accuracy']:.2f}" if history else f"wrote {output}")


def _plot(history: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    u = [h["update"] for h in history]
    for k in ("loss", "bc", "bc_imagined", "pred"):
        axes[0].plot(u, [h[k] for h in history], label=k)
    axes[0].set_yscale("log")
    axes[0].legend()
    axes[1].plot(u, [h["accuracy"] for h in history])
    axes[1].set_ylabel("teacher-label accuracy")
    for ax in axes:
        ax.set_xlabel("update")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
