"""C-JEPA runs: train the world model and actor-critic, evaluate a driving policy on a
scenario, and export the per-step latents W-JEPA is conditioned on.

Each run takes a frozen spec and an output path and returns its results as a dict; it
writes its artefacts atomically and never prints. Progress comes back through optional
callables (``progress(n)``: n more units done; the others are named per run).

Example::

    from pathlib import Path
    from rfwm.experiments.cjepa import TrainCJEPASpec, train_cjepa

    spec = TrainCJEPASpec.from_dict({"data": ["data/e1"], "updates": 3000, "seed": 0}).validate()
    result = train_cjepa(spec, Path("cjepa.pt"))
    result["final_episode"]["lap_completion"]          # lap fraction of the model's own episode
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.experiments.common import check_output_path, seed_param, write_history_csv, write_sidecar
from rfwm.experiments.memory_floors import check_batch_memory, check_episode_memory
from rfwm.experiments.radio import scenario_param
from rfwm.experiments.spec import Spec, param
from rfwm.infra.errors import InputError
from rfwm.sim_bridge.radio.atlas import GridConfig

#: step limit of a driving episode: 3000 steps of 35 ms = 105 s
EPISODE_MAX_STEPS = 3000
SPACING_HELP = f"Channel atlas grid spacing in m; none: the atlas's default grid ({GridConfig.spacing} m)."

Progress = Callable[[int], None]
AtlasProgress = Callable[[int, int], None]  # (nodes done, nodes in total) while an atlas is ray traced


@dataclass(frozen=True)
class TrainCJEPASpec(Spec):
    """``rfwm train-cjepa``: C-JEPA world model + actor-critic on replayed and own episodes."""

    env: str = param(
        "roadloop",
        "roadloop: the PyBullet robot (--scenario); carracing: Gym CarRacing-v3 (pretraining domain).",
        choices=("roadloop", "carracing"),
    )
    scenario: str = scenario_param()
    data: tuple[Path, ...] = param(
        (), "Episode directories from `rfwm collect` (repeatable). Without it, --prefill episodes are collected."
    )
    prefill: int = param(8, "pid-eps episodes to collect when no --data is given.", minimum=0)
    updates: int = param(3000, "Gradient updates in total.", minimum=1)
    collect_every: int = param(
        500,
        "Run one episode with the current policy every N updates (added to replay, with PID labels); 0: never.",
        minimum=0,
    )
    checkpoint_every: int = param(250, "Checkpoint every N updates.", minimum=1)
    max_steps: int = param(EPISODE_MAX_STEPS, "Step limit of the policy's episodes.", minimum=1)
    batch: int = param(16, "Replayed sequences per batch.", minimum=1)
    seq: int = param(32, "Sequence length of a replayed batch.", minimum=1)
    threads: int = param(2, "torch CPU threads.", minimum=1)
    spacing: float | None = param(None, SPACING_HELP)
    resume: bool = param(False, "Continue from OUTPUT's checkpoint (OUTPUT with .ckpt.pt).")
    init: Path | None = param(None, "Start from this trained model's weights (fine-tuning).")
    skip_bc: int = param(
        0, "K > 0: also clone the teacher on prior states imagined 1..K steps ahead (skipped uplinks).", minimum=0
    )
    stop_at_lap: bool = param(False, "Stop after the first policy episode that completes a lap (steps-to-lap studies).")
    seed: int = seed_param()

    def validate(self) -> "TrainCJEPASpec":
        super().validate()
        if not self.data and self.prefill == 0 and not self.resume:
            raise InputError("--prefill: need >= 1 episode to train on when no --data is given, got 0")
        check_episode_memory(self.max_steps)
        check_batch_memory(float(self.batch) * self.seq, "--batch/--seq")
        return self


@dataclass(frozen=True)
class EvalPolicySpec(Spec):
    """Evaluation of a trained driving policy (C-JEPA, DQN, ...) on a scenario: episodes
    i = 0..N-1 from reset seeds SEED+i."""

    model: Path | None = param(None, "Trained policy checkpoint; none: the policy's shipped model.")
    scenario: str = scenario_param()
    episodes: int = param(1, "Episodes to drive (reset seeds SEED, SEED+1, ...).", minimum=1)
    max_steps: int = param(EPISODE_MAX_STEPS, "Step limit per episode (35 ms each).", minimum=1)
    spacing: float | None = param(None, SPACING_HELP)
    seed: int = seed_param()

    def validate(self):
        super().validate()
        check_episode_memory(self.max_steps)
        return self


@dataclass(frozen=True)
class LatentsSpec(Spec):
    """``rfwm latents``: per-step C-JEPA latents and their open-loop imagination."""

    model: Path | None = param(None, "C-JEPA checkpoint; none: the shipped cjepa_e1.")
    data: Path | None = param(None, "Episode directory.")
    horizon: int = param(5, "Imagination steps H stored per step (h_imag, z_imag) for W-JEPA.", minimum=1)


# ---------------------------------------------------------------- shared run plumbing


def policy_env(scenario: str, spacing: float | None, max_steps: int, *, atlas_progress: AtlasProgress | None = None):
    """The discrete-action road-loop environment the learned policies (C-JEPA, DQN) drive;
    the atlas grid at ``spacing`` m (None: :class:`GridConfig`'s)."""
    from rfwm.experiments.data import make_env

    return make_env(scenario, None, "pid-discrete", max_steps, spacing, atlas_progress=atlas_progress)


def carracing_env(max_steps: int):
    """The CarRacing domain, or a one-line error when gymnasium's box2d extra is missing."""
    if max_steps < 1:
        raise InputError(f"--max-steps must be >= 1, got {max_steps}")
    try:
        import Box2D  # noqa: F401
    except ImportError:
        raise InputError(
            "CarRacing needs gymnasium's box2d extra: pip install 'box2d==2.3.10' 'pygame-ce>=2.1.3' "
            "(part of `make setup`)"
        ) from None
    from rfwm.sim_bridge.robot.carracing import CarRacingConfig, CarRacingDomain

    return CarRacingDomain(dataclasses.replace(CarRacingConfig(), max_steps=max_steps))


def _model_or_shipped(path: Path | None, name: str) -> Path:
    from rfwm.infra.model_registry import shipped_model

    return shipped_model(name) if path is None else Path(path)


# ---------------------------------------------------------------- evaluation


def evaluate_policy(
    spec: EvalPolicySpec,
    output: Path | None,
    make_policy: Callable[[], object],
    *,
    model_path: Path,
    on_episode: Callable[[dict], None] | None = None,
    progress: Progress | None = None,
    atlas_progress: AtlasProgress | None = None,
) -> dict:
    """Drive ``spec.episodes`` episodes (reset seeds ``spec.seed + i``) with fresh
    ``make_policy()`` policies in ``spec.scenario``. ``on_episode(summary)`` gets each
    episode's summary (steps, total_reward, lap_completion, termination, completion_time_s)
    as it ends. Returns ``{"model", "scenario", "seed", "episodes", "spec"}``, also written
    to ``output`` (.json) when given."""
    from rfwm.infra.io import save_json
    from rfwm.sim_bridge.robot.rollout import episode_summary, run_episode

    if output is not None:
        check_output_path(output, (".json",))
    env = policy_env(spec.scenario, spec.spacing, spec.max_steps, atlas_progress=atlas_progress)
    results = []
    try:
        for i in range(spec.episodes):
            rec = run_episode(env, make_policy(), seed=spec.seed + i, max_steps=spec.max_steps, teacher=False)
            results.append(episode_summary(rec))
            if on_episode is not None:
                on_episode(results[-1])
            if progress is not None:
                progress(1)
    finally:
        env.close()
    out = {
        "model": str(model_path),
        "scenario": spec.scenario,
        "seed": spec.seed,
        "episodes": results,
        "spec": spec.to_dict(),
    }
    if output is not None:
        save_json(output, out)
    return out


def evaluate_cjepa(
    spec: EvalPolicySpec,
    output: Path | None,
    *,
    on_episode: Callable[[dict], None] | None = None,
    progress: Progress | None = None,
    atlas_progress: AtlasProgress | None = None,
) -> dict:
    """:func:`evaluate_policy` with the C-JEPA policy of ``spec.model`` (None: the shipped cjepa_e1)."""
    from rfwm.cjepa.agent import CJEPAPolicy
    from rfwm.cjepa.trainer import model_from_checkpoint

    if output is not None:
        check_output_path(output, (".json",))
    path = _model_or_shipped(spec.model, "cjepa_e1")
    model, _ = model_from_checkpoint(path)
    return evaluate_policy(
        spec,
        output,
        lambda: CJEPAPolicy(model),
        model_path=path,
        on_episode=on_episode,
        progress=progress,
        atlas_progress=atlas_progress,
    )


# ---------------------------------------------------------------- latents


def export_latents(spec: LatentsSpec, output: Path, *, progress: Progress | None = None) -> dict:
    """Per-step latents of every episode of ``spec.data`` into ``output``/episode_NNNN.npz:
    h (T+1, 200), z (T+1, 1024) float32 (deterministic posterior), h_imag (T+1, H, 200)
    float16 and z_imag (T+1, H, 32) uint8 class indices of (h, z)_{t+k|t}, k = 1..H.
    Writes ``output``/latents.json and returns its content; ``progress(1)`` per episode."""
    from rfwm.cjepa.agent import episode_latent_arrays
    from rfwm.cjepa.trainer import model_from_checkpoint
    from rfwm.infra.io import file_sha256, save_json, save_npz

    if spec.data is None:
        raise InputError("--data is required: the episode directory to compute latents for")
    model_path = _model_or_shipped(spec.model, "cjepa_e1")
    model, _ = model_from_checkpoint(model_path)
    files = sorted(Path(spec.data).glob("episode_*.npz"))
    if not files:
        raise InputError(f"{spec.data}: no episode_*.npz files")
    output.mkdir(parents=True, exist_ok=True)
    for f in files:
        obs, actions = _episode_obs_actions(f)
        save_npz(output / f.name, **episode_latent_arrays(model, obs, actions, spec.horizon))
        if progress is not None:
            progress(1)
    info = {
        "model": str(model_path),
        "model_sha256": file_sha256(model_path),
        "data": str(spec.data),
        "episodes": len(files),
        "horizon": spec.horizon,
        "spec": spec.to_dict(),
    }
    save_json(output / "latents.json", info)
    return info


def _episode_obs_actions(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            obs, actions = z["obs"], z["action"]
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: not a readable episode file ({exc})") from None
    if actions.ndim != 1:
        raise InputError(f"{path}: latents need discrete actions (T,), got shape {actions.shape}")
    return obs, actions


# ---------------------------------------------------------------- training


@dataclass(frozen=True)
class _Hooks:
    progress: Progress | None = None
    on_update: Callable[[dict], None] | None = None
    on_resume: Callable[[int, Path], None] | None = None
    prefill_progress: Progress | None = None
    atlas_progress: AtlasProgress | None = None


def train_cjepa(
    spec: TrainCJEPASpec,
    output: Path,
    *,
    progress: Progress | None = None,
    on_update: Callable[[dict], None] | None = None,
    on_resume: Callable[[int, Path], None] | None = None,
    prefill_progress: Progress | None = None,
    atlas_progress: AtlasProgress | None = None,
) -> dict:
    """Train C-JEPA (world model + actor-critic) on replayed episodes and its own driving.

    Writes ``output`` (model .pt), ``output``.ckpt.pt (resume state), ``output``.json
    (params, results, spec), ``<stem>_curves.png``, ``<stem>_metrics.csv`` and
    ``<stem>_replay/`` (the policy's episodes). Returns the sidecar's results plus
    ``updates`` (gradient updates in total) and ``params``.

    Callbacks (all optional): ``progress(n)`` n more gradient updates; ``on_update(last)``
    the latest logged loss row, after each update; ``on_resume(updates, checkpoint)``
    training continues at ``updates``; ``prefill_progress(n)`` n more prefill episodes
    (0 when prefilling starts); ``atlas_progress(done, total)`` atlas nodes ray traced.
    """
    import torch

    hooks = _Hooks(progress, on_update, on_resume, prefill_progress, atlas_progress)
    check_output_path(output, (".pt",))
    torch.set_num_threads(spec.threads)
    torch.manual_seed(spec.seed)
    env = _training_env(spec, hooks.atlas_progress)
    try:
        replay = _training_replay(spec, env, hooks.prefill_progress)
        data_steps = replay.steps - len(replay.episodes)  # env transitions in the data before training
        trainer = _trainer(spec)
        t0 = time.perf_counter()
        start_updates, st = _run_updates(spec, output, env, trainer, replay, hooks)
        elapsed = time.perf_counter() - t0
        final = _episode_runner(spec, env, trainer.model)(len(st.online_files))  # the model as shipped, fresh seed
    finally:
        env.close()
    summary = {
        "steps": int(final["steps"]),
        "total_reward": float(final["total_reward"]),
        "lap_completion": float(final["lap_completion"]),
        "termination": str(final["termination"]),
    }
    return _write_training(spec, output, trainer, replay, st, summary, elapsed, start_updates, data_steps)


def _training_env(spec: TrainCJEPASpec, atlas_progress: AtlasProgress | None):
    if spec.env == "carracing":
        return carracing_env(spec.max_steps)
    return policy_env(spec.scenario, spec.spacing, spec.max_steps, atlas_progress=atlas_progress)


def _training_replay(spec: TrainCJEPASpec, env, prefill_progress: Progress | None):
    """The replay buffer: the ``spec.data`` directories, or ``spec.prefill`` fresh episodes
    (the CarRacing teacher / pid-eps, reset seeds 10000 + 100 SEED + i)."""
    from rfwm.cjepa.replay import Replay, align_episode
    from rfwm.sim_bridge.robot.rollout import Policy, run_episode

    replay = Replay()
    for d in spec.data:
        replay.add_dir(d)
    if spec.data:
        return replay
    if prefill_progress is not None:
        prefill_progress(0)
    for i in range(spec.prefill):
        seed = 10_000 + spec.seed * 100 + i
        if spec.env == "carracing":
            from rfwm.sim_bridge.robot.carracing import TeacherPolicy, run_carracing_episode

            rec = run_carracing_episode(
                env, TeacherPolicy(np.random.default_rng([spec.seed, i]), 0.2), seed=seed, max_steps=spec.max_steps
            )
        else:
            rec = run_episode(
                env, Policy("pid-eps", env, np.random.default_rng([spec.seed, i])), seed=seed, max_steps=spec.max_steps
            )
        replay.add(align_episode(rec), f"prefill:{i}")
        if prefill_progress is not None:
            prefill_progress(1)
    return replay


def _trainer(spec: TrainCJEPASpec):
    """A fresh C-JEPA (or ``spec.init``'s weights) and its trainer."""
    from rfwm.cjepa.networks import CJEPA, CJEPAConfig
    from rfwm.cjepa.trainer import TrainConfig, Trainer, model_from_checkpoint

    if spec.init is not None:
        model = model_from_checkpoint(spec.init)[0]
        model.train()
    else:
        model = CJEPA(CJEPAConfig())
    return Trainer(model, TrainConfig(batch=spec.batch, seq=spec.seq, skip_bc_steps=spec.skip_bc))


def _episode_runner(spec: TrainCJEPASpec, env, model) -> Callable[[int], dict]:
    """``collect(idx)``: one deterministic episode of the current policy (reset seed
    20000 + 100 SEED + idx); the model is left in training mode."""
    from rfwm.cjepa.agent import CJEPAPolicy
    from rfwm.sim_bridge.robot.rollout import run_episode

    def collect(idx: int) -> dict:
        policy = CJEPAPolicy(model, deterministic=True)
        seed = 20_000 + spec.seed * 100 + idx
        if spec.env == "carracing":
            from rfwm.sim_bridge.robot.carracing import run_carracing_episode

            rec = run_carracing_episode(env, policy, seed=seed, max_steps=spec.max_steps)
        else:
            rec = run_episode(env, policy, seed=seed, max_steps=spec.max_steps)
        model.train()
        return rec

    return collect


def _run_updates(spec: TrainCJEPASpec, output: Path, env, trainer, replay, hooks: _Hooks):
    """Resume when asked, then update until ``spec.updates`` (or the first lap with
    ``stop_at_lap``). Returns (updates at the start of this run, loop state)."""
    from rfwm.cjepa.loop import resume as resume_loop
    from rfwm.cjepa.loop import run

    ckpt = output.with_suffix(".ckpt.pt")
    state, rng = None, np.random.default_rng(spec.seed)
    if spec.resume:
        if not ckpt.exists():
            raise InputError(f"{ckpt}: no checkpoint to resume from")
        state, rng = resume_loop(trainer, replay, ckpt)
        if hooks.on_resume is not None:
            hooks.on_resume(trainer.updates, ckpt)
    start = done = trainer.updates

    def loop_progress(u: int, last: dict) -> None:
        nonlocal done
        if hooks.progress is not None:
            hooks.progress(u - done)
        done = u
        if hooks.on_update is not None:
            hooks.on_update(last)

    st = run(
        trainer,
        replay,
        rng,
        spec.updates,
        checkpoint_path=ckpt,
        online_dir=output.parent / f"{output.stem}_replay",
        collect=_episode_runner(spec, env, trainer.model),
        collect_every=spec.collect_every,
        checkpoint_every=spec.checkpoint_every,
        state=state,
        progress=loop_progress,
        seed=spec.seed,
        stop=(lambda s: s.episodes[-1]["lap_completion"] >= 1.0) if spec.stop_at_lap else None,
    )
    return start, st


def _write_training(
    spec: TrainCJEPASpec,
    output: Path,
    trainer,
    replay,
    st,
    summary: dict,
    elapsed: float,
    start_updates: int,
    data_steps: int,
) -> dict:
    """The model, its curves and metrics CSV, and the sidecar; returns the sidecar's results."""
    from rfwm.cjepa.loop import first_lap
    from rfwm.infra.checkpoints import save_checkpoint
    from rfwm.infra.io import file_sha256

    model = trainer.model
    save_checkpoint(
        output,
        {
            "format": "rfwm-cjepa/1",
            "model_config": dataclasses.asdict(model.cfg),
            "train_config": dataclasses.asdict(trainer.cfg),
            "model": model.state_dict(),
            "updates": trainer.updates,
            "extra": {"env": spec.env, "scenario": spec.scenario, "seed": spec.seed, "final_episode": summary},
        },
    )
    if st.history:
        plot_training_curves(st.history, st.episodes, output.parent / f"{output.stem}_curves.png")
        write_history_csv(st.history, output.parent / f"{output.stem}_metrics.csv")
    params = {
        "env": spec.env,
        "scenario": spec.scenario if spec.env == "roadloop" else None,
        "data": [str(d) for d in spec.data],
        "prefill": 0 if spec.data else spec.prefill,
        "stop_at_lap": spec.stop_at_lap,
        "updates": spec.updates,
        "collect_every": spec.collect_every,
        "max_steps": spec.max_steps,
        "threads": spec.threads,
        "seed": spec.seed,
        "init": None if spec.init is None else str(spec.init),
        "init_sha256": None if spec.init is None else file_sha256(spec.init),
        "model_config": dataclasses.asdict(model.cfg),
        "train_config": dataclasses.asdict(trainer.cfg),
        "spec": spec.to_dict(),
    }
    results = {
        "seconds_this_run": elapsed,
        "replay_steps": replay.steps,
        "policy_episodes": st.episodes,
        "final_episode": summary,
        "updates_per_s": (trainer.updates - start_updates) / max(elapsed, 1e-9),
        "data_env_steps": data_steps,
        "steps_to_lap": first_lap(st.episodes, data_steps),
    }
    write_sidecar(output, "train-cjepa", params, results)
    return results | {"updates": trainer.updates, "params": params}


def plot_training_curves(history: list[dict], episodes: list[dict], path: Path) -> None:
    """World-model losses, actor, critic and the policy's episodes vs update, as a PNG."""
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
