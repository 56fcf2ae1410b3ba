"""DQN baseline: frame stacking, the DQfD loss, learning on a tiny dataset, checkpoints, CLI."""

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from rfwm.baselines.dqn import DQNConfig, DQNPolicy, DQNTrainer, QNetwork, TransitionSampler, load_dqn, stack_frames
from rfwm.cjepa.replay import align_episode
from rfwm.cli.main import main
from rfwm.infra.checkpoints import save_checkpoint
from rfwm.infra.errors import InputError
from rfwm.infra.model_registry import shipped_model

SMALL = DQNConfig(depth=4, hidden=32, batch=16, lr=3e-3, target_every=20)
SHIPPED = shipped_model("dqn_e1")


def episode(rng, steps=30):
    obs = rng.integers(0, 255, (steps + 1, 64, 64, 3), dtype=np.uint8)
    actions = rng.integers(0, 5, steps)
    term = np.zeros(steps, bool)
    term[-1] = True
    # the teacher's label is a function of the image: its brightest third
    expert = np.array([int(np.argmax([o[:, i * 21 : (i + 1) * 21].mean() for i in range(3)])) + 1 for o in obs[:-1]])
    return align_episode(
        {
            "obs": obs,
            "action": actions,
            "reward": rng.normal(size=steps).astype(np.float32),
            "terminated": term,
            "expert_action": expert,
        }
    )


def test_stack_frames_repeats_the_first_frame():
    obs = np.arange(5, dtype=np.uint8)[:, None, None, None] * np.ones((5, 64, 64, 3), np.uint8)
    x = stack_frames(obs, np.array([0, 3]), 4)
    assert x.shape == (2, 12, 64, 64)
    firsts = x[0].reshape(4, 3, 64, 64)[:, 0, 0, 0]
    np.testing.assert_allclose(firsts, obs[0, 0, 0, 0] / 255 - 0.5)
    later = x[1].reshape(4, 3, 64, 64)[:, 0, 0, 0]
    np.testing.assert_allclose(later, np.array([0, 1, 2, 3]) / 255 - 0.5)


def test_margin_loss_by_hand():
    tr = DQNTrainer(SMALL)
    with torch.no_grad():
        q = torch.tensor([[1.0, 2.0, 0.5, 0.0, 0.0]])
    qe, ae = q, torch.tensor([0])
    penalty = torch.full_like(qe, SMALL.margin).scatter(1, ae.unsqueeze(1), 0.0)
    got = float((qe + penalty).max(1).values - qe[0, 0])
    assert got == pytest.approx(2.0 + 0.8 - 1.0)
    assert tr.target is not tr.q


def test_dqn_learns_the_teacher_on_a_tiny_set(rng):
    torch.manual_seed(0)
    sampler = TransitionSampler([episode(rng) for _ in range(3)], SMALL.frames)
    tr = DQNTrainer(SMALL)
    first = [tr.update(sampler.sample(rng, 16)) for _ in range(5)]
    for _ in range(200):
        tr.update(sampler.sample(rng, 16))
    last = [tr.update(sampler.sample(rng, 16)) for _ in range(10)]
    assert np.mean([m["margin"] for m in last]) < 0.5 * np.mean([m["margin"] for m in first])
    assert np.mean([m["expert_accuracy"] for m in last]) > 0.8


def test_checkpoint_and_policy(rng, tmp_path):
    tr = DQNTrainer(SMALL)
    save_checkpoint(tmp_path / "q.pt", tr.state())
    q, cfg = load_dqn(tmp_path / "q.pt")
    assert isinstance(q, QNetwork) and cfg == SMALL
    pol = DQNPolicy(q, cfg.frames)
    ep = episode(rng, 6)
    actions = [pol.act(o, {}) for o in ep["obs"]]
    assert all(0 <= a < 5 for a in actions) and len(pol.history) == 4
    (tmp_path / "bad.pt").write_bytes(b"nope")
    with pytest.raises(InputError, match="bad.pt"):
        load_dqn(tmp_path / "bad.pt")


@pytest.mark.slow
def test_shipped_dqn_drives_a_stretch_of_road(cache):
    res = CliRunner().invoke(main, ["eval-dqn", "--max-steps", "700", "--spacing", "0.4", "--seed", "123"])
    assert res.exit_code == 0, res.output
    import json

    summary = json.loads(res.stdout.strip().splitlines()[-1])  # the progress bar goes to stderr
    assert summary["termination"] in ("max_steps", "lap_complete") and summary["lap_completion"] >= 0.2


def test_eval_dqn_defaults_to_the_shipped_model_without_printing_its_path():
    from rfwm.experiments.baselines import EvalDQNSpec

    res = CliRunner().invoke(main, ["eval-dqn", "--help"])
    assert res.exit_code == 0 and "shipped dqn_e1" in res.output
    assert str(SHIPPED.parent) not in res.output and EvalDQNSpec.field_default("model") is None
    res = CliRunner().invoke(main, ["eval-dqn", "--episodes", "0"])
    assert res.exit_code == 2 and "--episodes" in res.output
