"""The one-call W-JEPA control step (numba) against the PyTorch model it copies."""

import numpy as np
import pytest
import torch

from rfwm.infra.errors import InputError
from rfwm.infra.fastnn import elu as _elu
from rfwm.wjepa.fast_step import FastPredictor
from rfwm.wjepa.networks import WJEPA, WJEPAConfig

SHAPES = {
    "csi": ((771,), 3),
    "csi_noside": ((771,), 0),
    "spectrogram": ((3, 16, 7), 3),
    "pi": ((6, 12, 12), 3),
    "odd_image": ((2, 5, 9), 0),
}


def _model(kind, conditioned, seed):
    shape, side = SHAPES[kind]
    torch.manual_seed(seed)
    m = WJEPA(WJEPAConfig(input_shape=shape, side_dim=side, kind=kind, conditioned=conditioned, horizon=5)).eval()
    with torch.no_grad():  # non-trivial normalisation statistics
        m.encoder.norm.mean.normal_()
        m.encoder.norm.std.uniform_(0.5, 2.0)
        m.encoder.side_norm.mean.normal_()
        m.encoder.side_norm.std.uniform_(0.5, 2.0)
        for p in m.parameters():
            p.mul_(2.0)  # push pre-activations to both ELU branches
    return m


@pytest.mark.parametrize("conditioned", [True, False])
@pytest.mark.parametrize("kind", sorted(SHAPES))
def test_fast_step_equals_the_model(kind, conditioned):
    rng = np.random.default_rng(len(kind) + conditioned)
    for seed in range(3):
        m = _model(kind, conditioned, seed)
        fast = FastPredictor(m)
        cfg = m.cfg
        for k_steps in (5, 1):
            x = (3 * rng.standard_normal((1,) + cfg.input_shape)).astype(np.float32)
            side = rng.standard_normal((1, cfg.side_dim)).astype(np.float32) if cfg.side_dim else None
            h = rng.standard_normal((1, k_steps, cfg.deter)).astype(np.float32)
            z = rng.integers(0, cfg.classes, (1, k_steps, cfg.groups))
            with torch.no_grad():
                ref = m.predict_power(
                    torch.from_numpy(x),
                    None if side is None else torch.from_numpy(side),
                    torch.from_numpy(h),
                    torch.from_numpy(z),
                )[0, 1:].numpy()
            got = fast(x[0], None if side is None else side[0], h[0], z[0])
            assert got.shape == (k_steps,) and got.dtype == np.float64
            np.testing.assert_allclose(got, ref, rtol=2e-5, atol=1e-7)
            # the agent hands z over as uint8 class indices: the same numbers
            np.testing.assert_array_equal(
                fast(x[0], None if side is None else side[0], h[0], z[0].astype(np.uint8)), got
            )


def test_elu_matches_expm1():
    from numba import njit

    @njit
    def apply(x, out):
        for i in range(x.shape[0]):
            out[i] = _elu(x[i])

    x = np.concatenate([-np.logspace(-12, 3, 5000), np.logspace(-12, 3, 500), [0.0, -0.0]]).astype(np.float32)
    out = np.empty_like(x)
    apply(x, out)
    exact = np.where(x > 0, x.astype(np.float64), np.expm1(np.clip(x.astype(np.float64), -100, 0)))
    np.testing.assert_allclose(out, exact, rtol=1.2e-7, atol=0)


def test_fast_step_rejects_bad_inputs():
    m = _model("pi", True, 0)
    fast = FastPredictor(m)
    x = np.zeros((6, 12, 12), np.float32)
    side = np.zeros(3, np.float32)
    h, z = np.zeros((5, 200), np.float32), np.zeros((5, 32), np.int64)
    with pytest.raises(InputError, match="q_t"):
        fast(x[:5], side, h, z)
    with pytest.raises(InputError, match="side"):
        fast(x, None, h, z)
    with pytest.raises(InputError, match="imagined"):
        fast(x, side, h[:, :10], z)
    with pytest.raises(InputError, match="class indices"):
        fast(x, side, h, z + 32)
    with pytest.raises(InputError, match="class indices"):
        fast(x, side, h, z - 1)
    with pytest.raises(InputError, match="class indices"):
        fast(x, side, h, (z + 32).astype(np.uint8))
    assert np.all(np.isfinite(fast(x, side, h, z.astype(np.float64))))  # integral floats are converted
