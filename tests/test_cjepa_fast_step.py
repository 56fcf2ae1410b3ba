"""C-JEPA's numba step functions (FastRSSM) and the agent that uses them, against PyTorch."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from rfwm.cjepa.agent import CJEPAAgent, _Imagination
from rfwm.cjepa.fast_step import FastRSSM, onehot_indices
from rfwm.cjepa.networks import CJEPA, CJEPAConfig

CFGS = [
    CJEPAConfig(depth=4, embed=32, deter=24, hidden=24, groups=4, classes=4),
    CJEPAConfig(depth=4, embed=40, deter=37, hidden=29, groups=6, classes=5),
]


def _model(cfg, seed):
    torch.manual_seed(seed)
    m = CJEPA(cfg).eval()
    with torch.no_grad():  # sharper logits and both ELU branches
        for p in m.parameters():
            p.mul_(1.5)
    return m


@pytest.mark.parametrize("cfg", CFGS)
def test_imagination_equals_torch(cfg, rng):
    for seed in range(3):
        m = _model(cfg, seed)
        fast = FastRSSM(m)
        for trial in range(10):
            h = rng.standard_normal(cfg.deter).astype(np.float32)
            z_idx = rng.integers(0, cfg.classes, cfg.groups)
            a = int(rng.integers(0, cfg.actions))
            zt = F.one_hot(torch.from_numpy(z_idx), cfg.classes).float().flatten()[None]
            with torch.no_grad():
                hs, zs, acts, ent = _Imagination(m, 5)(
                    torch.from_numpy(h)[None], zt, F.one_hot(torch.tensor([a]), cfg.actions).float()
                )
            fh, fz, fa, fe = fast.imagine(h, z_idx, a, 5)
            np.testing.assert_allclose(fh, hs.numpy(), rtol=1e-4, atol=1e-5)
            np.testing.assert_array_equal(fz, zs.numpy())
            np.testing.assert_array_equal(fa, acts.numpy())
            assert abs(fe - float(ent)) < 1e-5


@pytest.mark.parametrize("cfg", CFGS)
def test_step_prior_posterior_actor_equal_torch(cfg, rng):
    m = _model(cfg, 7)
    fast = FastRSSM(m)
    for trial in range(10):
        h = rng.standard_normal(cfg.deter).astype(np.float32)
        x = rng.standard_normal(cfg.embed).astype(np.float32)
        z_idx = rng.integers(-1, cfg.classes, cfg.groups)  # -1: an all-zero group
        a = int(rng.integers(-1, cfg.actions))  # -1: no previous action
        z = np.zeros((cfg.groups, cfg.classes), np.float32)
        z[z_idx >= 0, z_idx[z_idx >= 0]] = 1.0
        at = torch.zeros(1, cfg.actions) if a < 0 else F.one_hot(torch.tensor([a]), cfg.actions).float()
        with torch.no_grad():
            ht = m.rssm.step_deter(torch.from_numpy(h)[None], torch.from_numpy(z.reshape(1, -1)), at)
            prior = m.rssm.prior(ht)[0].numpy()
            post = m.rssm.posterior(ht, torch.from_numpy(x)[None])[0].numpy()
            act = int(m.actor(m.features(ht, torch.from_numpy(z.reshape(1, -1)))).argmax(-1))
        hf = fast.step_deter(h, z_idx, a)
        np.testing.assert_allclose(hf, ht[0].numpy(), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(fast.prior(hf), prior, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(fast.posterior(hf, x), post, rtol=1e-4, atol=1e-4)
        assert fast.act(hf, z_idx) == act


def test_agent_fast_path_follows_the_torch_agent(rng):
    cfg = CFGS[0]
    m = _model(cfg, 3)
    fast, slow = CJEPAAgent(m), CJEPAAgent(m)
    slow.fast = None  # the PyTorch path
    assert fast.fast is not None
    obs = rng.integers(0, 256, (60, 64, 64, 3), dtype=np.uint8)
    for t in range(60):
        for ag in (fast, slow):
            if t == 0 or t % 3:
                ag.observe(obs[t])
            else:
                ag.imagine_step()
        hs_f, zs_f, e_f = fast.imagine_ahead(4)
        hs_s, zs_s, e_s = slow.imagine_ahead(4)
        np.testing.assert_array_equal(zs_f, zs_s)
        np.testing.assert_allclose(hs_f, hs_s, rtol=1e-4, atol=1e-5)
        assert fast.act() == slow.act()
        assert fast.action_plan(3) == slow.action_plan(3)
        np.testing.assert_allclose(fast.h.numpy(), slow.h.numpy(), rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(fast.z.numpy(), slow.z.numpy().round())
        assert abs(fast.surprise - slow.surprise) < 1e-4
        np.testing.assert_allclose(fast.post_probs.numpy(), slow.post_probs.numpy(), rtol=1e-4, atol=1e-6)
        # the straight-through sample is one-hot only to rounding: resync to avoid drift
        slow.h, slow.z = fast.h.clone(), fast.z.clone()


def test_reused_imagination_is_bit_identical_to_a_fresh_one(rng):
    """The agent shifts its last rollout after a skipped uplink and reuses its first step
    for the next h; an agent that forgets its rollout before every call must agree bit
    for bit, through skips, observations, and executed actions that differ from the
    policy's (a buffered plan during an outage)."""
    cfg = CFGS[0]
    m = _model(cfg, 5)
    kept, fresh = CJEPAAgent(m), CJEPAAgent(m)
    obs = rng.integers(0, 256, (80, 64, 64, 3), dtype=np.uint8)
    calls = []
    imagine_raw = kept.fast.imagine_raw
    kept.fast.imagine_raw = lambda *a: calls.append(a[-1]) or imagine_raw(*a)
    for t in range(80):
        outs = []
        for ag in (kept, fresh):
            if ag is fresh:
                ag._imagined = None
            hs, zs, ent = ag.imagine_ahead(6)
            if ag is fresh:
                ag._imagined = None
            if t % 4 == 0:
                ag.observe(obs[t])
            else:
                ag.imagine_step()
            a = ag.act()
            if ag is fresh:
                ag._imagined = None
            plan = ag.action_plan(6)
            if t % 7 == 3:
                a = (a + 1) % cfg.actions  # the robot ran something else
            ag.set_prev_action(a)
            outs.append((hs, zs, ent, a, plan, ag.h.numpy().copy(), ag.z.numpy().copy(), ag.surprise))
        (hk, zk, ek, ak, pk, hhk, zzk, sk), (hf, zf, ef, af, pf, hhf, zzf, sf) = outs
        assert sk == sf  # the prior at h_t came from the rollout
        np.testing.assert_array_equal(hk, hf)
        np.testing.assert_array_equal(zk, zf)
        assert ek == ef and ak == af and pk == pf
        np.testing.assert_array_equal(hhk, hhf)
        np.testing.assert_array_equal(zzk, zzf)
    assert calls.count(1) > 20  # shifted rollouts did run
    assert len(calls) < 2 * 80  # and repeated states were reused


def test_agent_falls_back_to_torch_for_states_set_from_outside(rng):
    cfg = CFGS[0]
    m = _model(cfg, 4)
    agent = CJEPAAgent(m)
    agent.observe(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8))
    agent.z = torch.full_like(agent.z, 1.0 / cfg.classes)  # not one-hot
    assert agent._fast_state() is None
    agent.imagine_step()  # the PyTorch path
    assert onehot_indices(agent.z[0].numpy(), cfg.groups, cfg.classes) is not None
    assert agent._fast_state() is not None
    assert CJEPAAgent(m, deterministic=False).fast is None


def test_onehot_indices():
    z = np.zeros((3, 4), np.float32)
    z[0, 2] = 1.0
    z[2, 1] = 1.0 + 1e-7  # straight-through rounding
    np.testing.assert_array_equal(onehot_indices(z.ravel(), 3, 4), [2, -1, 1])
    z[1, 0] = 0.3
    assert onehot_indices(z.ravel(), 3, 4) is None


@pytest.mark.parametrize("depth", [4, 16])
def test_encoder_equals_torch(depth, rng):
    from rfwm.cjepa.fast_step import FastEncoder
    from rfwm.observation import normalize

    m = _model(CJEPAConfig(depth=depth, embed=48, deter=24, hidden=24, groups=4, classes=4), depth)
    fast = FastEncoder(m)
    for _ in range(5):
        obs = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
        with torch.no_grad():
            ref = m.encoder(torch.from_numpy(normalize(obs[None])))[0].numpy()
        got = fast(obs)
        assert got.shape == ref.shape and got.dtype == np.float32
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5 * float(np.abs(ref).max()))


def test_imagine_ahead_without_entropy(rng):
    """``entropy=False`` skips only the entropy: same states, and a later call that asks
    for it gets the value a fresh agent computes."""
    m = _model(CFGS[0], 6)
    a, b = CJEPAAgent(m), CJEPAAgent(m)
    obs = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    for ag in (a, b):
        ag.observe(obs)
    ha, za, ea = a.imagine_ahead(5, entropy=False)
    hb, zb, eb = b.imagine_ahead(5)
    np.testing.assert_array_equal(ha, hb)
    np.testing.assert_array_equal(za, zb)
    assert ea is None and isinstance(eb, float)
    assert a.imagine_ahead(5)[2] == eb
    assert a.imagine_ahead(5, entropy=False)[2] == eb  # once computed, it is kept
