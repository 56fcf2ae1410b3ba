"""The ViT-token baseline: token shapes and payload, loss falling on a tiny set, acting on
predicted tokens, checkpoint round trip (weights_only) and the train-vit CLI with resume."""

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from rfwm.baselines.vit import (
    ViTBaseline,
    ViTConfig,
    ViTPolicy,
    load_vit,
    sample_batch,
    transitions,
    vit_loss,
    vit_state,
)
from rfwm.cli.main import main
from rfwm.infra.io import save_npz
from rfwm.link.model import PAYLOAD_BITS
from rfwm.observation import render_mask


def tiny_episodes(n_eps: int, steps: int, rng) -> list[dict]:
    """Road bands drifting sideways; the teacher steers back towards the centre."""
    eps = []
    for _ in range(n_eps):
        offs = np.cumsum(rng.integers(-2, 3, size=steps + 1)).clip(-12, 12)
        masks = np.zeros((steps + 1, 64, 64), bool)
        for t, o in enumerate(offs):
            masks[t, :, 20 + o : 44 + o] = True
        expert = np.where(offs > 2, 2, np.where(offs < -2, 1, 3)).astype(np.int64)
        eps.append({"obs": render_mask(masks), "prev_action": np.concatenate([[-1], expert[:-1]]), "expert": expert})
    return eps


def test_tokens_shapes_and_payload():
    cfg = ViTConfig()
    m = ViTBaseline(cfg)
    tok = m.encode(torch.zeros(2, 3, 64, 64))
    assert tok.shape == (2, 196, 128) and cfg.tokens == 196
    assert PAYLOAD_BITS["vit_tokens"] == tok.shape[1] * tok.shape[2] * 16  # float16 tokens on the uplink
    assert m.predict(tok, torch.tensor([0, 3])).shape == tok.shape
    assert m.act_logits(tok).shape == (2, 5)


def test_loss_falls_and_policy_acts_on_predicted_tokens(rng):
    torch.manual_seed(0)
    eps = tiny_episodes(2, 40, rng)
    ei, ti = transitions(eps)
    model = ViTBaseline(ViTConfig(dim=32, mlp=64, heads=2))
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    fixed = sample_batch(eps, ei, ti, np.random.default_rng(0), 32)
    first = vit_loss(model, *fixed)[1]["loss"]
    for _ in range(40):
        loss, _ = vit_loss(model, *sample_batch(eps, ei, ti, rng, 16))
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert vit_loss(model, *fixed)[1]["loss"] < 0.7 * first
    pol = ViTPolicy(model)
    assert pol.step(None) == 0  # nothing seen yet: the last action
    a = pol.step(eps[0]["obs"][0])
    seen = pol.tokens.clone()
    b = pol.step(None)  # a lost uplink: predicted tokens
    assert 0 <= a < 5 and 0 <= b < 5 and not torch.equal(seen, pol.tokens)
    with pytest.raises(ValueError):
        transitions([{"expert": np.full(5, -1)}])


def test_checkpoint_round_trip(tmp_path):
    from rfwm.infra.checkpoints import save_checkpoint

    m = ViTBaseline(ViTConfig(dim=32, mlp=64, heads=2))
    save_checkpoint(tmp_path / "v.pt", vit_state(m, {"seed": 1}))
    back, meta = load_vit(tmp_path / "v.pt")
    assert meta == {"seed": 1}
    for k, v in m.state_dict().items():
        assert torch.equal(v, back.state_dict()[k])


def test_train_vit_cli_and_resume(tmp_path, rng):
    data = tmp_path / "eps"
    data.mkdir()
    for i, ep in enumerate(tiny_episodes(2, 12, rng)):
        save_npz(
            data / f"episode_{i:04d}.npz",
            obs=ep["obs"],
            action=ep["prev_action"][1:],
            reward=np.zeros(12, np.float32),
            terminated=np.zeros(12, bool),
            expert_action=ep["expert"][:-1],
        )
    out = tmp_path / "vit.pt"
    r = CliRunner()
    res = r.invoke(
        main,
        [
            "train-vit",
            "--data",
            str(data),
            "-o",
            str(out),
            "--updates",
            "2",
            "--batch",
            "2",
            "--checkpoint-every",
            "1",
            "--threads",
            "1",
            "--seed",
            "3",
        ],
    )
    assert res.exit_code == 0, res.output
    res = r.invoke(
        main,
        [
            "train-vit",
            "--data",
            str(data),
            "-o",
            str(out),
            "--updates",
            "4",
            "--batch",
            "2",
            "--checkpoint-every",
            "1",
            "--threads",
            "1",
            "--seed",
            "3",
            "--resume",
        ],
    )
    assert res.exit_code == 0, res.output
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["results"]["updates"] == 4 and side["results"]["transitions"] == 22
    load_vit(out)
    res = r.invoke(main, ["train-vit", "--data", str(tmp_path / "none"), "-o", str(tmp_path / "vit2.pt")])
    assert res.exit_code == 2 and "no episode_" in res.output
