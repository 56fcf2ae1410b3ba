"""C-JEPA: shapes, KL balancing, lambda-returns, learning on a tiny dataset, imagination,
checkpoints, the train/latents CLI and the shipped model."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from rfwm.cjepa.agent import CJEPAAgent, CJEPAPolicy, episode_latents, imagine
from rfwm.cjepa.losses import categorical_kl, kl_balanced, lambda_returns, variance_hinge
from rfwm.cjepa.networks import CJEPA, CJEPAConfig
from rfwm.cjepa.replay import Replay, align_episode
from rfwm.cjepa.trainer import TrainConfig, Trainer, load_checkpoint, model_from_checkpoint
from rfwm.cli.main import main
from rfwm.infra.checkpoints import save_checkpoint
from rfwm.infra.errors import InputError
from rfwm.infra.model_registry import shipped_model

SMALL = CJEPAConfig(depth=4, embed=32, deter=24, hidden=24, groups=4, classes=4)
SHIPPED = shipped_model("cjepa_e1")


def fake_episode(rng, steps=40):
    """Images whose bright column moves with the action; reward when the column is centred."""
    obs = np.zeros((steps + 1, 64, 64, 3), np.uint8)
    col, actions, rewards = 32, [], []
    for t in range(steps + 1):
        obs[t, :, max(col - 3, 0) : col + 3] = 200
        if t < steps:
            a = int(rng.integers(5))
            col = int(np.clip(col + {1: 4, 2: -4}.get(a, 0), 4, 60))
            actions.append(a)
            rewards.append(1.0 if abs(col - 32) < 6 else -0.1)
    term = np.zeros(steps, bool)
    term[-1] = True
    return {
        "obs": obs,
        "action": np.array(actions),
        "reward": np.array(rewards, np.float32),
        "terminated": term,
        "expert_action": np.where(np.array(actions) > 0, 0, 3),
    }


def test_shapes():
    m = CJEPA(SMALL)
    obs = torch.zeros(7, 3, 3, 64, 64)
    x = m.encoder(obs)
    assert x.shape == (7, 3, 32)
    acts = torch.zeros(7, 3, 5)
    first = torch.zeros(7, 3, dtype=torch.bool)
    first[0] = True
    h, z, prior, post = m.rssm.observe(x, acts, first)
    assert h.shape == (7, 3, 24) and z.shape == (7, 3, 16) and prior.shape == post.shape == (7, 3, 4, 4)
    # z is a concatenation of one-hot samples
    zz = z.detach().reshape(7, 3, 4, 4)
    assert torch.allclose(zz.sum(-1), torch.ones(7, 3, 4)) and torch.allclose(zz, zz.round(), atol=1e-6)
    assert m.reward_head(m.features(h, z)).shape == (7, 3, 1)
    assert m.policy(m.features(h[0], z[0])).logits.shape == (3, 5)
    assert CJEPAConfig().stoch == 1024 and CJEPAConfig().feat == 1224


def test_kl_balancing_formula():
    torch.manual_seed(0)
    p = torch.log_softmax(torch.randn(2, 3, 4), -1)
    q = torch.log_softmax(torch.randn(2, 3, 4), -1)
    kl = (q.exp() * (q - p)).sum((-1, -2))
    torch.testing.assert_close(categorical_kl(q, p), kl)
    torch.testing.assert_close(kl_balanced(q, p, 0.8), kl)  # same value, different gradients
    pr = p.clone().requires_grad_(True)
    po = q.clone().requires_grad_(True)
    kl_balanced(po, pr, 0.8).sum().backward()
    pr2 = p.clone().requires_grad_(True)
    po2 = q.clone().requires_grad_(True)
    categorical_kl(po2, pr2).sum().backward()
    torch.testing.assert_close(pr.grad, 0.8 * pr2.grad)
    torch.testing.assert_close(po.grad, 0.2 * po2.grad)
    assert float(kl_balanced(q, q, 0.8).sum()) == pytest.approx(0.0, abs=1e-6)


def test_lambda_return_by_hand():
    r = torch.tensor([[1.0], [2.0]])
    v = torch.tensor([[0.5], [1.0], [3.0]])
    g = torch.tensor([[0.9], [0.8]])
    lam = 0.5
    r1 = 2.0 + 0.8 * 3.0  # R_1 = r_1 + g_1 v_2 (R_2 = v_2)
    r0 = 1.0 + 0.9 * ((1 - lam) * 1.0 + lam * r1)
    torch.testing.assert_close(lambda_returns(r, v, g, lam), torch.tensor([[r0], [r1]]))
    # lam = 0: one-step TD targets; lam = 1: discounted Monte Carlo + bootstrap
    torch.testing.assert_close(lambda_returns(r, v, g, 0.0), torch.tensor([[1 + 0.9 * 1.0], [2 + 0.8 * 3.0]]))
    torch.testing.assert_close(lambda_returns(r, v, g, 1.0)[0], torch.tensor([1 + 0.9 * (2 + 0.8 * 3.0)]))


def test_variance_hinge():
    assert float(variance_hinge(torch.zeros(10, 4))) == pytest.approx(1.0, abs=1e-2)
    assert float(variance_hinge(torch.randn(1000, 4) * 3)) == 0.0


def test_replay_alignment_and_sampling(rng):
    ep = align_episode(fake_episode(rng, 30))
    assert ep["prev_action"][0] == -1 and ep["reward"][0] == 0 and ep["first"][0] and ep["terminal"][-1]
    assert ep["expert"][-1] == -1 and (ep["expert"][:-1] >= 0).all()
    rep = Replay()
    rep.add(ep)
    b = rep.sample(rng, 5, 10)
    assert b["obs"].shape == (10, 5, 64, 64, 3) and b["first"][0].all()
    with pytest.raises(InputError, match="observations"):
        rep.sample(rng, 2, 100)
    with pytest.raises(InputError, match="discrete"):
        align_episode(fake_episode(rng) | {"action": np.zeros((40, 2))})


def test_replay_files_errors_name_the_file(rng, tmp_path):
    from rfwm.cjepa.replay import load_episode_file

    np.savez(tmp_path / "episode_0000.npz", **(fake_episode(rng) | {"action": np.zeros((40, 2))}))
    with pytest.raises(InputError, match="episode_0000.npz.*discrete"):
        load_episode_file(tmp_path / "episode_0000.npz")
    (tmp_path / "episode_0001.npz").write_bytes(b"junk")
    with pytest.raises(InputError, match="episode_0001.npz"):
        load_episode_file(tmp_path / "episode_0001.npz")
    np.savez(tmp_path / "episode_0002.npz", obs=np.zeros((3, 64, 64, 3), np.uint8))
    with pytest.raises(InputError, match="lacks"):
        load_episode_file(tmp_path / "episode_0002.npz")
    with pytest.raises(InputError, match="no episode"):
        Replay().add_dir(tmp_path / "empty")


def tiny_trainer(rng, **train_overrides) -> tuple[Trainer, Replay]:
    """A small C-JEPA and its trainer over three fake episodes."""
    torch.manual_seed(0)
    rep = Replay()
    for _ in range(3):
        rep.add(align_episode(fake_episode(rng)))
    cfg = TrainConfig(batch=8, seq=12, horizon=5, imag_starts=32, wm_lr=3e-3, actor_lr=3e-3, **train_overrides)
    return Trainer(CJEPA(SMALL), cfg), rep


def test_losses_fall_on_a_tiny_dataset(rng):
    tr, rep = tiny_trainer(rng, reward_scale=1.0)
    first = [tr.update(rep.sample(rng, 8, 12)) for _ in range(5)]
    for _ in range(300):
        tr.update(rep.sample(rng, 8, 12))
    last = [tr.update(rep.sample(rng, 8, 12)) for _ in range(10)]
    mean = lambda rows, k: float(np.mean([r[k] for r in rows]))  # noqa: E731
    assert mean(last, "reward_nll") < 0.75 * mean(first, "reward_nll")
    # bc_accuracy here is above 0.9 on the Intel AVX-512 VM and 0.897 on an AMD AVX2 one
    # (same seed: torch's CPU kernels round differently per instruction set); 0.85 still
    # says the behaviour-cloning head learned (bc falls to ~0.25 from ~1.1 on both)
    assert mean(last, "bc") < 0.5 * mean(first, "bc") and mean(last, "bc_accuracy") > 0.85
    assert mean(last, "wm_loss") < mean(first, "wm_loss")


def test_skipped_uplink_cloning(rng):
    """BC on imagined prior states: finite, accurate after training, and its gradient reaches
    the RSSM's prior path (what the controller acts on while uplinks are skipped)."""
    tr, rep = tiny_trainer(rng, skip_bc_steps=3)
    b = rep.sample(rng, 8, 12)
    m = tr.update(b)
    assert np.isfinite(m["skip_bc"]) and 0 <= m["skip_bc_accuracy"] <= 1
    from rfwm.cjepa.trainer import batch_to_tensors

    bt = batch_to_tensors(b, 5)
    embed = tr.model.encoder(bt["obs"])
    h, z, _, _ = tr.model.rssm.observe(embed, bt["prev_action"], bt["first"])
    loss, _ = tr.skipped_uplink_bc(h, z, bt)
    tr.model.zero_grad()
    loss.backward()
    assert tr.model.rssm.prior_net[0].weight.grad.abs().sum() > 0
    for _ in range(150):
        last = tr.update(rep.sample(rng, 8, 12))
    assert last["skip_bc"] < m["skip_bc"]


def test_imagined_latents_per_step(rng):
    from rfwm.cjepa.agent import episode_latent_arrays, imagined_latents

    m = CJEPA(SMALL)
    ep = fake_episode(rng, 10)
    h, z = episode_latents(m, ep["obs"], ep["action"])
    hi, zi = imagined_latents(m, h, z, ep["action"], 3)
    assert hi.shape == (11, 3, 24) and zi.shape == (11, 3, 4) and zi.dtype == np.uint8
    for t in (0, 4, 7):
        hk, zk = imagine(m, h[t], z[t], ep["action"][t : t + 3])
        np.testing.assert_allclose(hi[t], hk, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(zi[t], zk.reshape(3, 4, 4).argmax(-1))
    np.testing.assert_allclose(hi[:-1, 0], h[1:], rtol=1e-5, atol=1e-6)  # one step ahead = the filter's next h
    arrays = episode_latent_arrays(m, ep["obs"], ep["action"], 3)
    assert arrays["h_imag"].dtype == np.float16 and set(arrays) == {"h", "z", "h_imag", "z_imag"}


def test_imagine_ahead_leaves_the_state(rng):
    m = CJEPA(SMALL)
    agent = CJEPAAgent(m)
    ep = fake_episode(rng, 6)
    agent.observe(ep["obs"][0])
    agent.act()
    before = [t.clone() for t in (agent.h, agent.z, agent.prev_action)]
    h, zi, ent = agent.imagine_ahead(4)
    assert h.shape == (4, 24) and zi.shape == (4, 4) and zi.dtype == np.uint8 and ent > 0
    for a, b in zip(before, (agent.h, agent.z, agent.prev_action)):
        torch.testing.assert_close(a, b)
    # the first imagined state is what imagine_step() then reaches
    agent.imagine_step()
    np.testing.assert_allclose(agent.h[0].numpy(), h[0], rtol=1e-5, atol=1e-6)


def test_imagination_and_agent(rng):
    m = CJEPA(SMALL)
    ep = fake_episode(rng, 12)
    h, z = episode_latents(m, ep["obs"], ep["action"])
    assert h.shape == (13, 24) and z.shape == (13, 16)
    hk, zk = imagine(m, h[4], z[4], ep["action"][4:9])
    assert hk.shape == (5, 24) and zk.shape == (5, 16)
    # the first imagined deterministic state equals the filter's next h (same h_{t-1}, z_{t-1}, a)
    np.testing.assert_allclose(hk[0], h[5], rtol=1e-5, atol=1e-6)
    agent = CJEPAAgent(m)
    for t in range(5):
        agent.observe(ep["obs"][t])
        assert agent.surprise >= -1e-6  # a KL divergence
        a = agent.act()
        assert 0 <= a < 5
    agent.imagine_step()
    assert agent.latents[0].shape == (24,)
    pol = CJEPAPolicy(m)
    pol.reset()
    assert 0 <= pol.act(ep["obs"][0], {}) < 5


def test_specs_are_the_home_of_the_defaults():
    from rfwm.experiments.cjepa import EvalPolicySpec, LatentsSpec, TrainCJEPASpec
    from rfwm.experiments.wjepa import TrainWJEPASpec

    spec = TrainCJEPASpec().validate()
    tc = TrainConfig()
    assert (tc.batch, tc.seq, tc.skip_bc_steps) == (spec.batch, spec.seq, spec.skip_bc)
    assert TrainWJEPASpec.field_default("horizon") == LatentsSpec.field_default("horizon")
    assert LatentsSpec().model is None and EvalPolicySpec().model is None  # None: the shipped model
    cell = TrainCJEPASpec.from_dict({"data": ["a", "b"], "stop_at_lap": True, "init": "m.pt"}).validate()
    assert cell.data == (Path("a"), Path("b")) and cell.init == Path("m.pt")
    for bad, match in (
        ({"updates": 0}, "--updates must be >= 1"),
        ({"skip_bc": -1}, "--skip-bc must be >= 0"),
        ({"env": "gym"}, "--env must be one of"),
    ):
        with pytest.raises(InputError, match=match):
            TrainCJEPASpec.from_dict(bad).validate()
    with pytest.raises(InputError, match="--episodes must be >= 1"):
        EvalPolicySpec(episodes=0).validate()


def test_checkpoint_round_trip(tmp_path):
    m = CJEPA(SMALL)
    tr = Trainer(m, TrainConfig())
    rng_np = np.random.default_rng(3)
    save_checkpoint(tmp_path / "c.pt", tr.state({"numpy_rng": rng_np.bit_generator.state, "history": [{"a": 1.0}]}))
    st = load_checkpoint(tmp_path / "c.pt")  # weights_only=True inside
    m2 = CJEPA(SMALL)
    tr2 = Trainer(m2, TrainConfig())
    extra = tr2.load_state(st)
    for p, q in zip(m.state_dict().values(), m2.state_dict().values()):
        torch.testing.assert_close(p, q)
    r2 = np.random.default_rng()
    r2.bit_generator.state = extra["numpy_rng"]
    assert r2.integers(1 << 30) == rng_np.integers(1 << 30)
    model, _ = model_from_checkpoint(tmp_path / "c.pt")
    assert isinstance(model, CJEPA)
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="bad.pt"):
        load_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(InputError, match="no such"):
        load_checkpoint(tmp_path / "missing.pt")


@pytest.mark.slow
def test_cli_train_resume_latents(cache, tmp_path):
    data = tmp_path / "data"
    res = CliRunner().invoke(
        main, ["collect", "--episodes", "2", "--max-steps", "50", "--spacing", "0.4", "-o", str(data)]
    )
    assert res.exit_code == 0, res.output
    out = tmp_path / "m.pt"
    common = [
        "train-cjepa",
        "--data",
        str(data),
        "-o",
        str(out),
        "--collect-every",
        "4",
        "--checkpoint-every",
        "4",
        "--max-steps",
        "40",
        "--batch",
        "2",
        "--seq",
        "8",
        "--spacing",
        "0.4",
        "--threads",
        "1",
    ]
    res = CliRunner().invoke(main, common + ["--updates", "4"])
    assert res.exit_code == 0, res.output
    for suffix in (".pt", ".ckpt.pt", ".json"):
        assert out.with_suffix(suffix).exists()
    assert (tmp_path / "m_curves.png").exists() and (tmp_path / "m_metrics.csv").exists()
    res = CliRunner().invoke(main, common + ["--updates", "8", "--resume"])
    assert res.exit_code == 0 and "resumed at update 4" in res.output
    side = json.loads(out.with_suffix(".json").read_text())
    assert len(side["results"]["policy_episodes"]) == 2
    lat = tmp_path / "lat"
    res = CliRunner().invoke(main, ["latents", "--model", str(out), "--data", str(data), "-o", str(lat)])
    assert res.exit_code == 0, res.output
    with np.load(lat / "episode_0000.npz") as z, np.load(data / "episode_0000.npz") as e:
        assert z["h"].shape == (e["obs"].shape[0], 200) and z["z"].shape == (e["obs"].shape[0], 1024)
    res = CliRunner().invoke(
        main, ["latents", "--model", str(tmp_path / "nope.pt"), "--data", str(data), "-o", str(tmp_path / "lat2")]
    )
    assert res.exit_code == 2 and "nope.pt" in res.output


@pytest.mark.slow
def test_shipped_model_drives_a_stretch_of_road(cache):
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv
    from rfwm.sim_bridge.robot.rollout import run_episode

    model, _ = model_from_checkpoint(SHIPPED)
    env = RoadLoopEnv("E1", grid=GridConfig(spacing=0.4), max_steps=700)
    rec = run_episode(env, CJEPAPolicy(model), seed=123, teacher=False)
    env.close()
    assert str(rec["termination"]) == "max_steps"  # still on the road after 24.5 s
    assert float(rec["lap_completion"]) >= 0.2
