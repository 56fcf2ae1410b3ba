"""``rfwm train-cjepa``, ``rfwm eval-cjepa`` and ``rfwm latents``."""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import click
import numpy as np

from rfwm.infra.errors import InputError
from rfwm.infra.io import file_sha256

from rfwm.cli.common import check_output_path, seed_option, user_errors, write_history_csv, write_sidecar
from rfwm.cli.radio import SCENARIO_HELP

DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "models" / "cjepa_e1.pt"


def _env(scenario, spacing, max_steps):
    """The discrete-action environment the learned policies drive (atlas progress bar included)."""
    from rfwm.cli.world import _make_env
    return _make_env(scenario, None, "pid-discrete", max_steps, spacing)


def check_eval_args(output, episodes, max_steps) -> None:
    if output is not None:
        check_output_path(output, (".json",))
    if episodes < 1 or max_steps < 1:
        raise InputError(f"--episodes and --max-steps must be >= 1, got {episodes}, {max_steps}")


def eval_options(fn):
    """Options shared by the policy-evaluation commands (eval-cjepa, eval-dqn)."""
    for opt in reversed([
            click.option("--scenario", default="E1", show_default=True, help=SCENARIO_HELP),
            click.option("--episodes", type=int, default=1, show_default=True),
            click.option("--max-steps", type=int, default=3000, show_default=True),
            click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15]."),
            click.option("-o", "--output", type=click.Path(path_type=Path), default=None, help="Metrics .json."),
            seed_option, user_errors]):
        fn = opt(fn)
    return fn


def evaluate_policy(make_policy, model_path, scenario, episodes, max_steps, spacing, output, seed) -> list[dict]:
    """Drive ``episodes`` episodes (seeds SEED+i) with fresh ``make_policy()`` policies;
    print one JSON line per episode and write them to ``output`` when given."""
    from rfwm.infra.io import save_json
    from rfwm.sim_bridge.robot.rollout import episode_summary, run_episode

    env = _env(scenario, spacing, max_steps)
    results = []
    for i in range(episodes):
        rec = run_episode(env, make_policy(), seed=seed + i, max_steps=max_steps, teacher=False)
        results.append(episode_summary(rec))
        click.echo(json.dumps(results[-1]))
    env.close()
    if output is not None:
        save_json(output, {"model": str(model_path), "scenario": scenario, "seed": seed, "episodes": results})
    return results


def _plot_curves(history: list[dict], episodes: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rfwm.infra.io import save_figure
    u = [h["update"] for h in history]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5))
    for k in ("kl", "reward_nll", "terminal_nll", "jepa"):
        axes[0, 0].semilogy(u, [max(h[k], 1e-6) for h in history], label=k)
    axes[0, 0].set_title("world model losses")
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].plot(u, [h["bc"] for h in history], label="BC cross-entropy")
    axes[0, 1].plot(u, [h["bc_accuracy"] for h in history], label="BC accuracy")
    axes[0, 1].plot(u, [h["entropy"] for h in history], label="policy entropy")
    axes[0, 1].set_title("actor")
    axes[0, 1].legend(fontsize=8)
    axes[1, 0].plot(u, [h["critic"] for h in history], label="critic loss")
    axes[1, 0].plot(u, [h["imag_return"] for h in history], label="imagined lambda-return")
    axes[1, 0].set_title("critic")
    axes[1, 0].legend(fontsize=8)
    if episodes:
        eu = [e["update"] for e in episodes]
        axes[1, 1].plot(eu, [e["lap_completion"] for e in episodes], "o-", label="lap completion")
        ax2 = axes[1, 1].twinx()
        ax2.plot(eu, [e["total_reward"] for e in episodes], "s--", color="tab:red", label="episode reward")
        ax2.set_ylabel("reward")
    axes[1, 1].set_title("policy episodes in the environment")
    axes[1, 1].set_ylim(-0.05, 1.05)
    for ax in axes.flat:
        ax.set_xlabel("update")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


@click.command("train-cjepa")
@click.option("--env", "env_name", type=click.Choice(["roadloop", "carracing"]), default="roadloop", show_default=True,
              help="roadloop: the PyBullet robot (--scenario); carracing: Gym CarRacing-v3 (pretraining domain).")
@click.option("--scenario", default="E1", show_default=True, help=SCENARIO_HELP)
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Trained model .pt (weights + config).")
@click.option("--data", "data_dirs", type=click.Path(path_type=Path), multiple=True,
              help="Episode directories from `rfwm collect` (repeatable). Without it, --prefill episodes are collected.")
@click.option("--prefill", type=int, default=8, show_default=True, help="pid-eps episodes to collect when no --data is given.")
@click.option("--updates", type=int, default=3000, show_default=True, help="Gradient updates in total.")
@click.option("--collect-every", type=int, default=500, show_default=True,
              help="Run one episode with the current policy every N updates (added to replay, with PID labels).")
@click.option("--checkpoint-every", type=int, default=250, show_default=True, help="Checkpoint every N updates.")
@click.option("--max-steps", type=int, default=3000, show_default=True, help="Step limit of the policy's episodes.")
@click.option("--batch", type=int, default=16, show_default=True)
@click.option("--seq", type=int, default=32, show_default=True, help="Sequence length of a replayed batch.")
@click.option("--threads", type=int, default=2, show_default=True, help="torch CPU threads.")
@click.option("--spacing", type=float, default=None, help="Channel atlas grid spacing in m [default: 0.15].")
@click.option("--resume", is_flag=True, help="Continue from OUTPUT's checkpoint (OUTPUT with .ckpt.pt).")
@click.option("--init", "init_path", type=click.Path(path_type=Path), default=None,
              help="Start from this trained model's weights (fine-tuning).")
@click.option("--skip-bc", type=int, default=0, show_default=True,
              help="K > 0: also clone the teacher on prior states imagined 1..K steps ahead (skipped uplinks).")
@click.option("--stop-at-lap", is_flag=True,
              help="Stop after the first policy episode that completes a lap (steps-to-lap studies).")
@seed_option
@user_errors
def train_cjepa_cmd(env_name, scenario, output, data_dirs, prefill, updates, collect_every, checkpoint_every,
                    max_steps, batch, seq, threads, spacing, resume, init_path, skip_bc, stop_at_lap, seed):
    """Train C-JEPA (world model + actor-critic) on replayed episodes and its own driving.

    The world model learns eq. (cjepa_loss) (+ the latent-prediction guard); the actor and
    critic learn in imagination, bootstrapped by behaviour cloning of the PID teacher's
    labels (recorded on every replayed state, the policy's own episodes included). Writes
    OUTPUT (model), OUTPUT.ckpt.pt (resume state, every --checkpoint-every updates),
    OUTPUT.json (config and results), OUTPUT_curves.png, OUTPUT_metrics.csv and
    OUTPUT_replay/ (the policy's episodes).

    \b
    Examples:
      rfwm collect --scenario E1 --controller pid-eps --episodes 8 -o data/ --seed 100
      rfwm train-cjepa --scenario E1 --data data/ -o models/cjepa_e1.pt --updates 3000 --seed 0
      rfwm train-cjepa --scenario E1 --data data/ -o models/cjepa_e1.pt --updates 4000 --resume
      rfwm train-cjepa --scenario E1 --data data/ --init base.pt --skip-bc 4 -o tuned.pt --updates 800
      rfwm train-cjepa --env carracing --data data/carracing -o models/cjepa_carracing.pt --updates 1500
      rfwm train-cjepa --data data/e1_few --init models/cjepa_carracing.pt --stop-at-lap -o ft.pt

    OUTPUT.json records ``steps_to_lap``: the env steps (replayed data set + the policy's
    episodes) until the first policy episode that completed a lap.
    """
    import torch
    from tqdm import tqdm

    from rfwm.cjepa.agent import CJEPAPolicy
    from rfwm.cjepa.loop import first_lap, run
    from rfwm.cjepa.loop import resume as resume_loop
    from rfwm.cjepa.networks import CJEPA, CJEPAConfig
    from rfwm.cjepa.replay import Replay, align_episode
    from rfwm.cjepa.trainer import TrainConfig, Trainer
    from rfwm.infra.checkpoints import save_checkpoint
    from rfwm.sim_bridge.robot.rollout import Policy, run_episode

    check_output_path(output, (".pt",))
    for name, v in (("--updates", updates), ("--batch", batch), ("--seq", seq), ("--threads", threads)):
        if v < 1:
            raise InputError(f"{name} must be >= 1, got {v}")
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    ckpt = output.with_suffix(".ckpt.pt")
    online_dir = output.parent / f"{output.stem}_replay"
    if env_name == "carracing":
        from rfwm.sim_bridge.robot.carracing import TeacherPolicy, run_carracing_episode

        from rfwm.cli.carracing import carracing_env
        env = carracing_env(max_steps)
    else:
        env = _env(scenario, spacing, max_steps)
    replay = Replay()
    for d in data_dirs:
        replay.add_dir(d)
    if not data_dirs and env_name == "carracing":
        for i in tqdm(range(prefill), desc="prefill (teacher)", unit="episode"):
            rec = run_carracing_episode(env, TeacherPolicy(np.random.default_rng([seed, i]), 0.2),
                                        seed=10_000 + seed * 100 + i, max_steps=max_steps)
            replay.add(align_episode(rec), f"prefill:{i}")
    elif not data_dirs:
        for i in tqdm(range(prefill), desc="prefill (pid-eps)", unit="episode"):
            rec = run_episode(env, Policy("pid-eps", env, np.random.default_rng([seed, i])), seed=10_000 + seed * 100 + i,
                              max_steps=max_steps)
            replay.add(align_episode(rec), f"prefill:{i}")
    data_steps = replay.steps - len(replay.episodes)      # env transitions in the data before training
    if skip_bc < 0:
        raise InputError(f"--skip-bc must be >= 0, got {skip_bc}")
    if init_path is not None:
        from rfwm.cjepa.trainer import model_from_checkpoint
        model = model_from_checkpoint(init_path)[0]
        model.train()
    else:
        model = CJEPA(CJEPAConfig())
    trainer = Trainer(model, TrainConfig(batch=batch, seq=seq, skip_bc_steps=skip_bc))
    state, rng = None, np.random.default_rng(seed)
    if resume:
        if not ckpt.exists():
            raise InputError(f"{ckpt}: no checkpoint to resume from")
        state, rng = resume_loop(trainer, replay, ckpt)
        click.echo(f"resumed at update {trainer.updates} from {ckpt}")

    def collect(idx: int) -> dict:
        policy = CJEPAPolicy(model, deterministic=True)
        if env_name == "carracing":
            rec = run_carracing_episode(env, policy, seed=20_000 + seed * 100 + idx, max_steps=max_steps)
        else:
            rec = run_episode(env, policy, seed=20_000 + seed * 100 + idx, max_steps=max_steps)
        model.train()
        return rec

    bar = tqdm(total=updates, initial=trainer.updates, desc="train-cjepa", unit="update")

    def progress(u, last):
        bar.update(u - bar.n)
        if last:
            bar.set_postfix(kl=f"{last['kl']:.2f}", bc_acc=f"{last['bc_accuracy']:.2f}")

    t0 = time.perf_counter()
    start_updates = trainer.updates
    st = run(trainer, replay, rng, updates, checkpoint_path=ckpt, online_dir=online_dir, collect=collect,
             collect_every=collect_every, checkpoint_every=checkpoint_every, state=state, progress=progress, seed=seed,
             stop=(lambda s: s.episodes[-1]["lap_completion"] >= 1.0) if stop_at_lap else None)
    bar.close()
    elapsed = time.perf_counter() - t0
    final = collect(len(st.online_files))          # the model as shipped, on a fresh seed
    summary = {"steps": int(final["steps"]), "total_reward": float(final["total_reward"]),
               "lap_completion": float(final["lap_completion"]), "termination": str(final["termination"])}
    save_checkpoint(output, {"format": "rfwm-cjepa/1", "model_config": dataclasses.asdict(model.cfg),
                             "train_config": dataclasses.asdict(trainer.cfg), "model": model.state_dict(),
                             "updates": trainer.updates, "extra": {"env": env_name, "scenario": scenario, "seed": seed,
                                                                   "final_episode": summary}})
    if st.history:
        _plot_curves(st.history, st.episodes, output.parent / f"{output.stem}_curves.png")
        write_history_csv(st.history, output.parent / f"{output.stem}_metrics.csv")
    write_sidecar(output, "train-cjepa", {
        "env": env_name, "scenario": scenario if env_name == "roadloop" else None,
        "data": [str(d) for d in data_dirs], "prefill": 0 if data_dirs else prefill, "stop_at_lap": stop_at_lap,
        "updates": updates, "collect_every": collect_every, "max_steps": max_steps, "threads": threads, "seed": seed,
        "init": None if init_path is None else str(init_path),
        "init_sha256": None if init_path is None else file_sha256(init_path),
        "model_config": dataclasses.asdict(model.cfg), "train_config": dataclasses.asdict(trainer.cfg)},
        {"seconds_this_run": elapsed, "replay_steps": replay.steps, "policy_episodes": st.episodes,
         "final_episode": summary, "updates_per_s": (trainer.updates - start_updates) / max(elapsed, 1e-9),
         "data_env_steps": data_steps, "steps_to_lap": first_lap(st.episodes, data_steps)})
    env.close()
    click.echo(f"wrote {output}: {trainer.updates} updates; final episode {json.dumps(summary)}")


@click.command("eval-cjepa")
@click.option("--model", "model_path", type=click.Path(path_type=Path), default=DEFAULT_MODEL, show_default=True)
@eval_options
def eval_cjepa_cmd(model_path, scenario, episodes, max_steps, spacing, output, seed):
    """Drive with a trained C-JEPA policy and report lap completion, time and reward.

    \b
    Example:
      rfwm eval-cjepa --model models/cjepa_e1.pt --episodes 3 --seed 7 -o eval.json
    """
    from rfwm.cjepa.agent import CJEPAPolicy
    from rfwm.cjepa.trainer import model_from_checkpoint

    check_eval_args(output, episodes, max_steps)
    model, _ = model_from_checkpoint(model_path)
    evaluate_policy(lambda: CJEPAPolicy(model), model_path, scenario, episodes, max_steps, spacing, output, seed)


@click.command("latents")
@click.option("--model", "model_path", type=click.Path(path_type=Path), default=DEFAULT_MODEL, show_default=True)
@click.option("--data", "data_dir", type=click.Path(path_type=Path), required=True, help="Episode directory.")
@click.option("-o", "--output", type=click.Path(path_type=Path), required=True, help="Output directory.")
@click.option("--horizon", type=int, default=5, show_default=True,
              help="Imagination steps H stored per step (h_imag, z_imag) for W-JEPA.")
@seed_option
@user_errors
def latents_cmd(model_path, data_dir, output, horizon, seed):
    """Per-step C-JEPA latents (h_t, z_t) for every episode of a collected directory.

    Writes OUTPUT/episode_NNNN.npz with h (T+1, 200) and z (T+1, 1024) float32 (deterministic
    posterior), and the open-loop imagination from every step with the actions taken:
    h_imag (T+1, H, 200) float16 and z_imag (T+1, H, 32) uint8 class indices of
    (h, z)_{t+k|t}, k = 1..H -- what W-JEPA is conditioned on. Also OUTPUT/latents.json.

    \b
    Example:
      rfwm latents --model models/cjepa_e1.pt --data data/ -o latents/
    """
    from rfwm.cjepa.agent import episode_latent_arrays
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.infra.io import save_json, save_npz

    if horizon < 1:
        raise InputError(f"--horizon must be >= 1, got {horizon}")
    model, _ = model_from_checkpoint(model_path)
    files = sorted(Path(data_dir).glob("episode_*.npz"))
    if not files:
        raise InputError(f"{data_dir}: no episode_*.npz files")
    output.mkdir(parents=True, exist_ok=True)
    with click.progressbar(files, label="latents", file=sys.stderr) as bar:
        for f in bar:
            try:
                with np.load(f, allow_pickle=False) as z:
                    obs, actions = z["obs"], z["action"]
            except (OSError, ValueError, KeyError) as exc:
                raise InputError(f"{f}: not a readable episode file ({exc})") from None
            if actions.ndim != 1:
                raise InputError(f"{f}: latents need discrete actions (T,), got shape {actions.shape}")
            save_npz(output / f.name, **episode_latent_arrays(model, obs, actions, horizon))
    save_json(output / "latents.json", {"model": str(model_path), "model_sha256": file_sha256(model_path),
                                        "data": str(data_dir), "episodes": len(files), "horizon": horizon,
                                        "seed": seed})
    click.echo(f"wrote latents of {len(files)} episode(s) to {output}")
