import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import warnings  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402

warnings.filterwarnings("ignore", message="The input point cloud has more columns than rows")
warnings.filterwarnings("ignore", message="The input matrix is square")


def assert_same_diagram(got: np.ndarray, ref: np.ndarray, tol: float = 1e-6) -> None:
    """Equal as multisets within ``tol`` (L-inf optimal matching, infinite bars by birth)."""
    got = np.asarray(got, dtype=np.float64).reshape(-1, 2)
    ref = np.asarray(ref, dtype=np.float64).reshape(-1, 2)
    assert got.shape == ref.shape, f"{got.shape} != {ref.shape}\n{got}\n{ref}"
    gi, ri = np.isinf(got[:, 1]), np.isinf(ref[:, 1])
    assert gi.sum() == ri.sum(), "different number of infinite bars"
    np.testing.assert_allclose(np.sort(got[gi, 0]), np.sort(ref[ri, 0]), atol=tol, rtol=0)
    a, b = got[~gi], ref[~ri]
    if len(a):
        cost = np.maximum(np.abs(a[:, None, 0] - b[None, :, 0]), np.abs(a[:, None, 1] - b[None, :, 1]))
        r, c = linear_sum_assignment(cost)
        assert cost[r, c].max() <= tol, f"max matched distance {cost[r, c].max()}"


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A fresh atlas/world cache directory (RFWM_CACHE_DIR) shared by one test module."""
    d = tmp_path_factory.mktemp("rfwm_cache")
    mp = pytest.MonkeyPatch()
    mp.setenv("RFWM_CACHE_DIR", str(d))
    yield d
    mp.undo()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
