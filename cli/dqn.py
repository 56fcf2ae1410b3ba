"""``rfwm train-dqn`` and ``rfwm eval-dqn``: the model-free DQN baseline."""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import click
import numpy as np

from rfwm.infra.errors import InputError

from rfwm.cli.cjepa import _env, check_eval_args, eval_options
from rfwm.cli.common import check_output_path, seed_option, user_errors, write_sidecar
from rfwm.cli.radio import SCENARIO_HELP

DEFAULT_DQN = Path(__file__).resolve().parent.parent / "models" / "dqn_e1.pt"


@click.command("train-dqn")
@click.option("--scenario", default="E1", show_default=True, help=SCENARIO_HELP)
@click.option("--data", "data_dirs", type=click.Path(path_type=Path), multiple=True, required=True,
              help="Episode directories from `rfwm collect` (repeatable).")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Trained Q-network .pt.")
@click.option("--updates", type=int, default=12000, show_default=True)
@click.option("--collect-every", type=int, default=2000, show_default=True,
              help="Run one greedy episode every N updates (added to replay with PID labels).")
@click.option("--checkpoint-every", type=int, default=1000, show_default=True)
@click.option("--max-steps", type=int, default=3000, show_default=True)
@click.option("--threads", type=int, default=2, show_default=True)
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@click.option("--resume", is_flag=True, help="Continue from OUTPUT's checkpoint (OUTPUT with .ckpt.pt).")
@seed_option
@user_errors
def train_dqn_cmd(scenario, data_dirs, output, updates, collect_every, checkpoint_every, max_steps, threads,
                  spacing, resume, seed):
    """Train the DQN baseline (DQfD-style: double-DQN TD + margin loss on the PID teacher's labels).

    Same observations (CarRacing-style images, 4-frame stack), actions and episodes as
    C-JEPA. Writes OUTPUT, OUTPUT.ckpt.pt (resume), OUTPUT.json, OUTPUT_replay/.

    \b
    Example:
      rfwm train-dqn --scenario E1 --data data/e1_pid_eps -o models/dqn_e1.pt --updates 12000 --seed 0
    """
    import torch
    from tqdm import tqdm

    from rfwm.cjepa.replay import Replay, align_episode
    from rfwm.infra.checkpoints import load_checkpoint, save_checkpoint
    from rfwm.baselines.dqn import DQN_FORMAT, DQNConfig, DQNPolicy, DQNTrainer, TransitionSampler
    from rfwm.infra.io import save_npz
    from rfwm.sim_bridge.robot.rollout import run_episode

    check_output_path(output, (".pt",))
    if updates < 1 or threads < 1:
        raise InputError(f"--updates and --threads must be >= 1, got {updates}, {threads}")
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    replay = Replay()
    for d in data_dirs:
        replay.add_dir(d)
    trainer = DQNTrainer(DQNConfig())
    sampler = TransitionSampler(list(replay.episodes), trainer.cfg.frames)
    rng = np.random.default_rng(seed)
    ckpt = output.with_suffix(".ckpt.pt")
    online_dir = output.parent / f"{output.stem}_replay"
    episodes, online = [], []
    if resume:
        from rfwm.cjepa.replay import load_episode_file
        if not ckpt.exists():
            raise InputError(f"{ckpt}: no checkpoint to resume from")
        extra = trainer.load_state(load_checkpoint(ckpt, DQN_FORMAT))
        rng.bit_generator.state = extra["numpy_rng"]
        episodes, online = list(extra["episodes"]), list(extra["online_files"])
        for f in online:
            sampler.add(load_episode_file(f))
        click.echo(f"resumed at update {trainer.updates} from {ckpt}")
    env = _env(scenario, spacing, max_steps)

    def greedy_episode(idx):
        rec = run_episode(env, DQNPolicy(trainer.q, trainer.cfg.frames), seed=30_000 + seed * 100 + idx,
                          max_steps=max_steps)
        trainer.q.train()
        return rec

    t0 = time.perf_counter()
    start = trainer.updates
    with tqdm(total=updates, initial=trainer.updates, desc="train-dqn", unit="update") as bar:
        while trainer.updates < updates:
            m = trainer.update(sampler.sample(rng, trainer.cfg.batch))
            bar.update(1)
            u = trainer.updates
            if u % 100 == 0:
                bar.set_postfix(acc=f"{m['expert_accuracy']:.2f}", td=f"{m['td']:.3f}")
            if collect_every > 0 and u % collect_every == 0:
                idx = len(online)
                rec = greedy_episode(idx)
                path = online_dir / f"episode_{idx:04d}.npz"
                save_npz(path, **rec)
                sampler.add(align_episode(rec))
                online.append(str(path))
                episodes.append({"update": u, "steps": int(rec["steps"]), "total_reward": float(rec["total_reward"]),
                                 "lap_completion": float(rec["lap_completion"]), "termination": str(rec["termination"])})
            if u % checkpoint_every == 0 or u == updates:
                save_checkpoint(ckpt, trainer.state({"numpy_rng": rng.bit_generator.state, "episodes": episodes,
                                                     "online_files": online}))
    elapsed = time.perf_counter() - t0
    final = greedy_episode(len(online))
    summary = {"steps": int(final["steps"]), "total_reward": float(final["total_reward"]),
               "lap_completion": float(final["lap_completion"]), "termination": str(final["termination"])}
    save_checkpoint(output, {"format": DQN_FORMAT, "config": dataclasses.asdict(trainer.cfg), "q": trainer.q.state_dict(),
                             "updates": trainer.updates, "extra": {"scenario": scenario, "seed": seed}})
    write_sidecar(output, "train-dqn", {"scenario": scenario, "data": [str(d) for d in data_dirs], "updates": updates,
                                        "collect_every": collect_every, "threads": threads, "seed": seed,
                                        "config": dataclasses.asdict(trainer.cfg)},
                  {"seconds_this_run": elapsed, "updates_per_s": (trainer.updates - start) / max(elapsed, 1e-9),
                   "policy_episodes": episodes, "final_episode": summary})
    env.close()
    click.echo(f"wrote {output}: {trainer.updates} updates; final episode {json.dumps(summary)}")


@click.command("eval-dqn")
@click.option("--model", "model_path", type=click.Path(path_type=Path), default=DEFAULT_DQN, show_default=True)
@eval_options
def eval_dqn_cmd(model_path, scenario, episodes, max_steps, spacing, output, seed):
    """Drive with the DQN baseline and report lap completion, time and reward.

    \b
    Example:
      rfwm eval-dqn --model models/dqn_e1.pt --episodes 3 --seed 7
    """
    from rfwm.baselines.dqn import DQNPolicy, load_dqn

    from rfwm.cli.cjepa import evaluate_policy

    check_eval_args(output, episodes, max_steps)
    q, cfg = load_dqn(model_path)
    evaluate_policy(lambda: DQNPolicy(q, cfg.frames), model_path, scenario, episodes, max_steps, spacing, output, seed)
