"""The baselines' runs: training the DQN (``rfwm train-dqn``), driving with it
(``rfwm eval-dqn``) and training the ViT-token baseline (``rfwm train-vit``).

Each run is described by a frozen spec (:class:`TrainDQNSpec`, :class:`EvalDQNSpec`,
:class:`TrainViTSpec`) and executed by one function that writes its artefacts and returns
its metrics; the CLI only parses options into the spec and prints the summary.

Example::

    spec = TrainViTSpec(data=(Path("data/e1_vit_eps"),), updates=1500)
    result = train_vit(spec, Path("models/vit_e1.pt"))     # {"updates": 1500, "final": {...}, ...}
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from rfwm.experiments.cjepa import EPISODE_MAX_STEPS, SPACING_HELP, EvalPolicySpec, policy_env
from rfwm.experiments.common import check_output_path, seed_param, write_history_csv, write_sidecar
from rfwm.experiments.memory_floors import check_batch_memory, check_episode_memory
from rfwm.experiments.radio import scenario_param
from rfwm.experiments.spec import Spec, param
from rfwm.infra.errors import InputError

Progress = Callable[[int], None] | None
GREEDY_SEED = 30_000  # train-dqn's greedy episode i of seed s uses GREEDY_SEED + 100 s + i
VIT_LOG_EVERY = 50  # train-vit averages its loss parts over this many updates per history row
VIT_GRAD_CLIP = 10.0  # train-vit clips the gradient norm to this
VIT_TRAIN_FORMAT = "rfwm-vit-train/1"


# ----------------------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class TrainDQNSpec(Spec):
    """``rfwm train-dqn``: DQfD-style training on replayed episodes and the policy's own."""

    scenario: str = scenario_param()
    data: tuple[Path, ...] = param((), "Episode directories from `rfwm collect` (repeatable).")
    updates: int = param(12000, "Gradient updates in total.", minimum=1)
    collect_every: int = param(
        2000, "Run one greedy episode every N updates (added to replay with PID labels); 0: never.", minimum=0
    )
    checkpoint_every: int = param(1000, "Checkpoint every N updates.", minimum=1)
    max_steps: int = param(EPISODE_MAX_STEPS, "Step limit of the greedy episodes.", minimum=1)
    threads: int = param(2, "torch CPU threads.", minimum=1)
    spacing: float | None = param(None, SPACING_HELP)
    resume: bool = param(False, "Continue from OUTPUT's checkpoint (OUTPUT with .ckpt.pt).")
    seed: int = seed_param()

    def validate(self) -> "TrainDQNSpec":
        super().validate()
        _require_data(self.data)
        check_episode_memory(self.max_steps)
        return self


@dataclass(frozen=True)
class TrainViTSpec(Spec):
    """``rfwm train-vit``: BC of the PID teacher on tokens and predicted tokens + next-token prediction."""

    data: tuple[Path, ...] = param((), "Episode directories from `rfwm collect --controller pid-eps` (repeatable).")
    updates: int = param(1500, "Gradient updates in total.", minimum=1)
    batch: int = param(16, "Transitions per update.", minimum=1)
    lr: float = param(3e-4, "Adam learning rate (> 0).")
    checkpoint_every: int = param(250, "Checkpoint every N updates.", minimum=1)
    threads: int = param(2, "torch CPU threads.", minimum=1)
    resume: bool = param(False, "Continue from OUTPUT's checkpoint (OUTPUT with .ckpt.pt).")
    seed: int = seed_param()

    def validate(self) -> "TrainViTSpec":
        super().validate()
        if not self.lr > 0:
            raise InputError(f"--lr must be > 0, got {self.lr:g}")
        _require_data(self.data)
        check_batch_memory(self.batch, "--batch")
        return self


def _require_data(data: tuple[Path, ...]) -> None:
    if not data:
        raise InputError("--data: at least one episode directory is required, got none")


# ------------------------------------------------------------------------- shared output helpers


def _tick(progress: Progress, n: int = 1) -> None:
    if progress is not None:
        progress(n)


def _episode_row(rec: dict) -> dict:
    return {
        "steps": int(rec["steps"]),
        "total_reward": float(rec["total_reward"]),
        "lap_completion": float(rec["lap_completion"]),
        "termination": str(rec["termination"]),
    }


# ------------------------------------------------------------------------------------- train-dqn


@dataclass
class _DQNRun:
    """The mutable state of one train-dqn run (what its checkpoint restores)."""

    trainer: object
    sampler: object
    rng: np.random.Generator
    ckpt: Path
    online_dir: Path
    episodes: list = dataclasses.field(default_factory=list)  # summaries of the greedy episodes
    online: list = dataclasses.field(default_factory=list)  # their episode files
    resumed_at: int | None = None


def _dqn_setup(spec: TrainDQNSpec, output: Path) -> _DQNRun:
    """Replay of the data, a fresh trainer and sampler, restored from the checkpoint on --resume."""
    import torch

    from rfwm.baselines.dqn import DQN_FORMAT, DQNConfig, DQNTrainer, TransitionSampler
    from rfwm.cjepa.replay import Replay, load_episode_file
    from rfwm.infra.checkpoints import checkpoint_errors, load_checkpoint

    torch.set_num_threads(spec.threads)
    torch.manual_seed(spec.seed)
    replay = Replay()
    for d in spec.data:
        replay.add_dir(d)
    trainer = DQNTrainer(DQNConfig())
    run = _DQNRun(
        trainer,
        TransitionSampler(list(replay.episodes), trainer.cfg.frames),
        np.random.default_rng(spec.seed),
        output.with_suffix(".ckpt.pt"),
        output.parent / f"{output.stem}_replay",
    )
    if spec.resume:
        if not run.ckpt.exists():
            raise InputError(f"{run.ckpt}: no checkpoint to resume from")
        with checkpoint_errors(run.ckpt, DQN_FORMAT):
            extra = trainer.load_state(load_checkpoint(run.ckpt, DQN_FORMAT))
            run.rng.bit_generator.state = extra["numpy_rng"]
            run.episodes, run.online = list(extra["episodes"]), list(extra["online_files"])
        for f in run.online:
            run.sampler.add(load_episode_file(f))
        run.resumed_at = trainer.updates
    return run


def _greedy_episode(run: _DQNRun, env, spec: TrainDQNSpec, idx: int) -> dict:
    from rfwm.baselines.dqn import DQNPolicy
    from rfwm.sim_bridge.robot.rollout import run_episode

    tr = run.trainer
    rec = run_episode(
        env, DQNPolicy(tr.q, tr.cfg.frames), seed=GREEDY_SEED + spec.seed * 100 + idx, max_steps=spec.max_steps
    )
    tr.q.train()
    return rec


def _dqn_collect(run: _DQNRun, env, spec: TrainDQNSpec) -> None:
    """One greedy episode into the replay and OUTPUT_replay/."""
    from rfwm.cjepa.replay import align_episode
    from rfwm.infra.io import save_npz

    idx = len(run.online)
    rec = _greedy_episode(run, env, spec, idx)
    path = run.online_dir / f"episode_{idx:04d}.npz"
    save_npz(path, **rec)
    run.sampler.add(align_episode(rec))
    run.online.append(str(path))
    run.episodes.append({"update": run.trainer.updates} | _episode_row(rec))


def _dqn_updates(run: _DQNRun, env, spec: TrainDQNSpec, progress: Progress, on_metrics) -> None:
    """Gradient updates up to ``spec.updates``, greedy episodes and checkpoints on the way."""
    from rfwm.infra.checkpoints import save_checkpoint

    tr = run.trainer
    _tick(progress, tr.updates)
    while tr.updates < spec.updates:
        m = tr.update(run.sampler.sample(run.rng, tr.cfg.batch))
        _tick(progress)
        u = tr.updates
        if u % 100 == 0 and on_metrics is not None:
            on_metrics({"update": u} | m)
        if spec.collect_every > 0 and u % spec.collect_every == 0:
            _dqn_collect(run, env, spec)
        if u % spec.checkpoint_every == 0 or u == spec.updates:
            save_checkpoint(
                run.ckpt,
                tr.state(
                    {"numpy_rng": run.rng.bit_generator.state, "episodes": run.episodes, "online_files": run.online}
                ),
            )


def train_dqn(
    spec: TrainDQNSpec, output: Path, *, progress: Progress = None, on_metrics=None, atlas_progress=None
) -> dict:
    """Train the DQN baseline (double-DQN TD + margin loss on the PID teacher's labels) on
    ``spec.data`` and its own greedy episodes. Writes OUTPUT (the Q-network .pt),
    OUTPUT.ckpt.pt (resume state), OUTPUT.json and OUTPUT_replay/. ``progress(n)`` counts
    updates, ``on_metrics(dict)`` gets the latest update's metrics every 100 updates.
    Returns the final greedy episode, the updates done and ``resumed_at`` (None unless resumed)."""
    from rfwm.baselines.dqn import DQN_FORMAT
    from rfwm.infra.checkpoints import save_checkpoint

    spec.validate()
    check_output_path(output, (".pt",))
    run = _dqn_setup(spec, output)
    env = policy_env(spec.scenario, spec.spacing, spec.max_steps, atlas_progress=atlas_progress)
    try:
        t0 = time.perf_counter()
        start = run.trainer.updates
        _dqn_updates(run, env, spec, progress, on_metrics)
        elapsed = time.perf_counter() - t0
        final = _episode_row(_greedy_episode(run, env, spec, len(run.online)))
    finally:
        env.close()
    tr = run.trainer
    save_checkpoint(
        output,
        {
            "format": DQN_FORMAT,
            "config": dataclasses.asdict(tr.cfg),
            "q": tr.q.state_dict(),
            "updates": tr.updates,
            "extra": {"scenario": spec.scenario, "seed": spec.seed},
        },
    )
    results = {
        "seconds_this_run": elapsed,
        "updates_per_s": (tr.updates - start) / max(elapsed, 1e-9),
        "policy_episodes": run.episodes,
        "final_episode": final,
    }
    write_sidecar(output, "train-dqn", spec.to_dict() | {"config": dataclasses.asdict(tr.cfg)}, results)
    return results | {"updates": tr.updates, "resumed_at": run.resumed_at, "checkpoint": str(run.ckpt)}


# -------------------------------------------------------------------------------------- eval-dqn


@dataclass(frozen=True)
class EvalDQNSpec(EvalPolicySpec):
    """``rfwm eval-dqn``: the policy evaluation with a trained DQN."""

    model: Path | None = param(None, "Trained Q-network .pt from `rfwm train-dqn`; none: the shipped dqn_e1.")


def evaluate_dqn(
    spec: EvalDQNSpec, output: Path | None = None, *, progress: Progress = None, on_episode=None, atlas_progress=None
) -> dict:
    """:func:`rfwm.experiments.cjepa.evaluate_policy` with the greedy DQN policy of
    ``spec.model`` (None: the shipped dqn_e1): episode i from reset seed SEED+i, a fresh
    frame stack each; ``on_episode(summary)`` as each ends; OUTPUT (.json) when given."""
    from rfwm.baselines.dqn import DQNPolicy, load_dqn
    from rfwm.experiments.cjepa import evaluate_policy
    from rfwm.infra.model_registry import shipped_model

    spec.validate()
    check_output_path(output, (".json",))
    model_path = spec.model if spec.model is not None else shipped_model("dqn_e1")
    q, cfg = load_dqn(model_path)
    return evaluate_policy(
        spec,
        output,
        lambda: DQNPolicy(q, cfg.frames),
        model_path=model_path,
        on_episode=on_episode,
        progress=progress,
        atlas_progress=atlas_progress,
    )


# ------------------------------------------------------------------------------------- train-vit


@dataclass
class _ViTRun:
    model: object
    opt: object
    rng: np.random.Generator
    ckpt: Path
    step: int = 0
    history: list = dataclasses.field(default_factory=list)
    spent: float = 0.0  # training seconds of earlier runs (resume)


def _vit_data(data: tuple[Path, ...]):
    """The labelled episodes of ``data`` and their (episode, t) transition indices."""
    from rfwm.baselines.vit import transitions
    from rfwm.cjepa.replay import load_episode_file

    files = [f for d in data for f in sorted(Path(d).glob("episode_*.npz"))]
    if not files:
        raise InputError(f"{', '.join(map(str, data))}: no episode_*.npz files (run rfwm collect)")
    episodes = [load_episode_file(f) for f in files]
    try:
        ep_idx, t_idx = transitions(episodes)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    return episodes, ep_idx, t_idx


def _vit_setup(spec: TrainViTSpec, output: Path) -> _ViTRun:
    import torch

    from rfwm.baselines.vit import ViTBaseline, ViTConfig
    from rfwm.infra.checkpoints import checkpoint_errors, load_checkpoint

    torch.manual_seed(spec.seed)
    model = ViTBaseline(ViTConfig())
    run = _ViTRun(
        model,
        torch.optim.Adam(model.parameters(), lr=spec.lr),
        np.random.default_rng(spec.seed),
        Path(str(output.with_suffix("")) + ".ckpt.pt"),
    )
    if spec.resume:
        st = load_checkpoint(run.ckpt, VIT_TRAIN_FORMAT)
        with checkpoint_errors(run.ckpt, VIT_TRAIN_FORMAT):
            model.load_state_dict(st["model"])
            run.opt.load_state_dict(st["optimizer"])
            run.step, run.history, run.spent = int(st["step"]), list(st["history"]), float(st["train_s"])
            run.rng.bit_generator.state = st["rng"]
            torch.set_rng_state(st["torch_rng"])
    model.train()
    return run


def _vit_updates(run: _ViTRun, data, spec: TrainViTSpec, progress: Progress, on_metrics) -> float:
    """Updates up to ``spec.updates`` with history rows and checkpoints; returns the seconds spent."""
    import torch

    from rfwm.baselines.vit import sample_batch, vit_loss
    from rfwm.infra.checkpoints import save_checkpoint

    episodes, ep_idx, t_idx = data
    sums, n = {}, 0
    t0 = time.perf_counter()
    _tick(progress, run.step)
    while run.step < spec.updates:
        loss, parts = vit_loss(run.model, *sample_batch(episodes, ep_idx, t_idx, run.rng, spec.batch))
        run.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(run.model.parameters(), VIT_GRAD_CLIP)
        run.opt.step()
        run.step += 1
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v
        n += 1
        _tick(progress)
        if run.step % VIT_LOG_EVERY == 0 or run.step == spec.updates:
            run.history.append({"update": run.step} | {k: v / n for k, v in sums.items()})
            if on_metrics is not None:
                on_metrics(run.history[-1])
            sums, n = {}, 0
        if run.step % spec.checkpoint_every == 0 or run.step == spec.updates:
            save_checkpoint(
                run.ckpt,
                {
                    "format": VIT_TRAIN_FORMAT,
                    "model": run.model.state_dict(),
                    "optimizer": run.opt.state_dict(),
                    "step": run.step,
                    "history": run.history,
                    "train_s": run.spent + time.perf_counter() - t0,
                    "rng": run.rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                },
            )
    return time.perf_counter() - t0


def train_vit(spec: TrainViTSpec, output: Path, *, progress: Progress = None, on_metrics=None) -> dict:
    """Train the ViT-token baseline on ``spec.data``. Writes OUTPUT, OUTPUT.ckpt.pt (every
    ``checkpoint_every`` updates; resume), OUTPUT.json, OUTPUT_metrics.csv and
    OUTPUT_curves.png. ``progress(n)`` counts updates; ``on_metrics(row)`` gets each history
    row (every 50 updates). Returns the model's meta (episodes, transitions, train_s, final row)."""
    import torch

    from rfwm.baselines.vit import load_vit, vit_state
    from rfwm.infra.checkpoints import save_checkpoint

    spec.validate()
    check_output_path(output, (".pt",))
    torch.set_num_threads(spec.threads)
    data = _vit_data(spec.data)
    run = _vit_setup(spec, output)
    wall = run.spent + _vit_updates(run, data, spec, progress, on_metrics)
    history = run.history
    meta = {
        "data": [str(d) for d in spec.data],
        "episodes": len(data[0]),
        "transitions": int(len(data[1])),
        "updates": spec.updates,
        "batch": spec.batch,
        "lr": spec.lr,
        "seed": spec.seed,
        "train_s": wall,
        "final": history[-1] if history else None,
    }
    output.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(output, vit_state(run.model.eval(), meta))
    load_vit(output)  # the file round-trips (weights_only)
    write_sidecar(output, "train-vit", spec.to_dict() | {"config": run.model.cfg.to_dict()}, meta)
    if history:
        stem = output.with_suffix("")
        write_history_csv(history, Path(f"{stem}_metrics.csv"))
        plot_vit_curves(history, Path(f"{stem}_curves.png"))
    return meta


def plot_vit_curves(history: list[dict], path: Path) -> None:
    """The loss parts (log scale) and the teacher-label accuracy over updates, as PNG."""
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
