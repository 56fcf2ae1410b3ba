import numpy as np
import persim
import pytest
import ripser
from conftest import assert_same_diagram
from hypothesis import given, settings
from hypothesis import strategies as st

import rfwm


def _ripser(points, **kw):
    return ripser.ripser(np.asarray(points, dtype=np.float64), maxdim=1, **kw)["dgms"]


def _check_cloud(points, **kw):
    got = rfwm.persistence_diagrams(points, maxdim=1, **kw)
    thresh = kw.get("threshold")
    ref = _ripser(points, **({} if thresh is None else {"thresh": thresh}))
    assert len(got) == 2 and all(g.dtype == np.float64 and g.shape[1] == 2 for g in got)
    for g, r in zip(got, ref):
        assert_same_diagram(g, r)
    return got


def test_random_and_structured_clouds(rng):
    for trial in range(120):
        n = int(rng.integers(3, 70))
        kind = trial % 6
        if kind == 0:
            pts = rng.standard_normal((n, int(rng.integers(1, 6))))
        elif kind == 1:  # many ties and duplicate points
            pts = np.round(rng.standard_normal((n, 2)) * 2) / 2
        elif kind == 2:  # noisy circle: one long H1 bar
            t = rng.uniform(0, 2 * np.pi, n)
            pts = np.c_[np.cos(t), np.sin(t)] + 0.05 * rng.standard_normal((n, 2))
        elif kind == 3:  # two circles
            t = rng.uniform(0, 2 * np.pi, n)
            pts = np.c_[np.cos(t) + 3 * (t > np.pi), np.sin(t)]
        elif kind == 4:  # integer grid: massive ties
            pts = rng.integers(0, 4, size=(n, 3)).astype(float)
        else:  # delay embedding of a noisy sine
            s = np.sin(np.arange(n + 12) * 0.3) + 0.1 * rng.standard_normal(n + 12)
            pts = rfwm.delay_embedding(s, int(rng.integers(2, 8)))
        _check_cloud(pts)


def test_bitmap_and_heap_reductions_agree(rng):
    """Both working-column representations of the H1 reduction give ripser's diagrams,
    on clouds with many non-apparent columns (ties, circles, larger N)."""
    from rfwm.representations import _rips_kernels as RK

    for trial in range(40):
        n = int(rng.integers(20, 160))
        if trial % 2:
            pts = rng.integers(0, 5, size=(n, 3)).astype(float)
        else:
            t = rng.uniform(0, 2 * np.pi, n)
            pts = np.c_[np.cos(t), np.sin(t), 0.3 * rng.standard_normal(n)]
        dist = RK.pairwise_distances_f32(np.ascontiguousarray(pts))
        ref = ripser.ripser(pts, maxdim=1)["dgms"]
        for max_bits in (RK.BITMAP_MAX_BITS, 0):
            got = RK.rips_diagrams(dist, -1.0, 1, max_bits)
            assert_same_diagram(got[0], ref[0])
            assert_same_diagram(got[1], ref[1])


def test_circle_has_one_long_loop():
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    h0, h1 = _check_cloud(np.c_[np.cos(t), np.sin(t)])
    assert np.isinf(h0[:, 1]).sum() == 1
    pers = h1[:, 1] - h1[:, 0]
    assert pers.max() > 1.0 and np.sort(pers)[-2:-1].max(initial=0) < 0.2


@pytest.mark.parametrize(
    "pts",
    [
        np.zeros((1, 2)),
        np.array([[0.0, 0], [1, 0]]),
        np.zeros((5, 3)),  # N<3, all duplicates
        np.c_[np.arange(10.0), np.zeros(10)],  # collinear
        np.c_[np.arange(10.0), 2 * np.arange(10.0)],
        np.repeat(np.array([[0.0, 0], [1, 1], [2, 0]]), 3, axis=0),  # repeated triangle
    ],
)
def test_degenerate_clouds(pts):
    _check_cloud(pts)


def test_constant_series_embedding():
    pts = rfwm.delay_embedding(np.full(50, 3.0), 5)
    h0, h1 = _check_cloud(pts)
    assert h0.tolist() == [[0.0, np.inf]] and h1.shape == (0, 2)


def test_user_threshold_gives_essential_classes():
    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    pts = np.c_[np.cos(t), np.sin(t), np.zeros(30)]
    pts = np.r_[pts, pts + [5.0, 0, 0]]
    for thr in (0.25, 0.5, 1.0, 3.0):
        got = _check_cloud(pts, threshold=thr)
        assert np.isinf(got[0][:, 1]).sum() >= 1


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 45), d=st.integers(1, 4), seed=st.integers(0, 2**31), scale=st.sampled_from([1e-3, 1.0, 30.0]))
def test_property_matches_ripser(n, d, seed, scale):
    pts = np.random.default_rng(seed).standard_normal((n, d)) * scale
    got = rfwm.persistence_diagrams(pts)
    ref = _ripser(pts)
    for g, r in zip(got, ref):
        assert_same_diagram(g, r, tol=1e-6 * max(1.0, scale))


def test_maxdim0_and_bad_points():
    assert len(rfwm.persistence_diagrams(np.random.rand(10, 2), maxdim=0)) == 1
    for bad, match in [
        (np.zeros((0, 2)), "empty"),
        (np.array([[np.nan, 0.0]]), "NaN"),
        (np.zeros((2, 2, 2)), "shape"),
        (np.array([["a"]]), "numeric"),
    ]:
        with pytest.raises(rfwm.InputError, match=match):
            rfwm.persistence_diagrams(bad)
    with pytest.raises(rfwm.InputError, match="maxdim"):
        rfwm.persistence_diagrams(np.zeros((3, 2)), maxdim=2)


def test_delay_embedding_shapes_and_values():
    x = np.arange(10.0)
    e = rfwm.delay_embedding(x, 3, 2)
    assert e.shape == (6, 3) and e[1].tolist() == [1.0, 3.0, 5.0]
    m = rfwm.delay_embedding(np.c_[x, -x], 2, 1)
    assert m.shape == (9, 4) and m[0].tolist() == [0.0, -0.0, 1.0, -1.0]
    with pytest.raises(rfwm.InputError, match="too short"):
        rfwm.delay_embedding(x, 6, 2)
    with pytest.raises(rfwm.InputError, match="dim must be >= 1"):
        rfwm.delay_embedding(x, 0)


def _persim(dgm, br, pr, ps, sigma, weight="persistence", wp=None):
    pim = persim.PersistenceImager(
        birth_range=br,
        pers_range=pr,
        pixel_size=ps,
        weight=weight,
        weight_params=wp or ({"n": 1.0} if weight == "persistence" else {}),
        kernel_params={"sigma": sigma},
    )
    return pim.transform(dgm)


def test_persistence_image_matches_persim(rng):
    for trial in range(150):
        n = int(rng.integers(1, 40))
        b = rng.uniform(0, 2, n)
        dgm = np.c_[b, b + rng.exponential(0.5, n)]
        br = (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(1, 3)))
        pr = (float(rng.uniform(-0.2, 0.1)), float(rng.uniform(0.5, 3)))
        ps = float(rng.uniform(0.05, 0.4))
        sigma = [float(rng.uniform(0.001, 0.5)), [[0.1, 0.0], [0.0, 0.02]], 1.0][trial % 3]
        if trial % 2:
            weight, wp = "persistence", {"n": float(rng.choice([1.0, 2.0, 0.5]))}
        else:
            weight, wp = "linear_ramp", {"low": 0.1, "high": 2.0, "start": 0.1, "end": 1.0}
        ref = _persim(dgm, br, pr, ps, sigma, weight, wp)
        got = rfwm.persistence_image(dgm, br, pr, ps, sigma=sigma, weight=weight, weight_params=wp)
        assert got.shape == ref.shape
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=0)


def test_erfc_saturates_where_the_kernel_skips_it():
    """The image kernels skip scipy's erfc where it is exactly 2 (arguments <= -6) or
    exactly 0 (>= 27); check that on dense grids, and that images of points far outside
    the grid (saturated CDF rows) and of H0 diagrams (equal births) still equal persim's."""
    import scipy.special as sp

    neg = np.concatenate([-np.linspace(6.0, 40.0, 400_001), -np.logspace(np.log10(40), 300, 2000), [-np.inf]])
    pos = np.concatenate([np.linspace(27.0, 60.0, 400_001), np.logspace(np.log10(60), 300, 2000), [np.inf]])
    assert np.all(sp.erfc(neg) == 2.0) and np.all(sp.erfc(pos) == 0.0)
    rng = np.random.default_rng(11)
    for trial in range(40):
        n = int(rng.integers(1, 30))
        b = rng.uniform(-5, 8, n)
        dgm = np.c_[b, b + rng.exponential(2.0, n)]
        if trial % 2:
            dgm[:, 0] = 0.0  # H0-like: equal births
        br, pr, ps, sigma = (0.0, 2.0), (0.0, 2.0), 0.1, float(rng.choice([0.001, 0.01, 0.1]))
        np.testing.assert_allclose(
            rfwm.persistence_image(dgm, br, pr, ps, sigma=sigma), _persim(dgm, br, pr, ps, sigma), rtol=1e-9, atol=0
        )


def test_persistence_image_infinite_and_h0():
    h0 = np.array([[0.0, 0.5], [0.0, 1.2], [0.0, np.inf]])
    img = rfwm.persistence_image(h0, (-0.05, 0.05), (0, 2), 0.1, sigma=0.01)
    assert img.shape == (1, 20) and np.all(np.isfinite(img))
    np.testing.assert_allclose(img, _persim(h0[:2], (-0.05, 0.05), (0, 2), 0.1, 0.01), rtol=1e-9)
    clipped = rfwm.persistence_image(h0, (-0.05, 0.05), (0, 2), 0.1, sigma=0.01, infinite="clip")
    assert np.all(np.isfinite(clipped)) and clipped.sum() > img.sum()
    empty = rfwm.persistence_image(np.zeros((0, 2)), (0, 1), (0, 1), 0.25)
    assert empty.shape == (4, 4) and not empty.any()
    for kw, match in [
        (dict(pixel_size=5.0), "pixels"),
        (dict(sigma=-1.0), "positive"),
        (dict(sigma=[[1, 0.5], [0.5, 1]]), "correlated"),
        (dict(weight="cubic"), "unknown weight"),
        (dict(infinite="keep"), "infinite"),
    ]:
        args = dict(birth_range=(0, 1), pers_range=(0, 1), pixel_size=0.1) | kw
        for _ in range(2):  # the memoised set-up caches results, never errors
            with pytest.raises(rfwm.InputError, match=match):
                rfwm.persistence_image(h0, **args)


def test_repeated_images_with_memoised_setup(rng):
    """Hashable parameters are set up once per parameter set; every call still equals persim
    for its own parameters, and list/array/dict parameters (set up per call) agree."""
    dgm = np.c_[rng.uniform(0, 1, 12), np.zeros(12)]
    dgm[:, 1] = dgm[:, 0] + rng.exponential(0.4, 12)
    for _ in range(2):
        for sigma in (0.01, 0.02, np.float64(0.01)):
            for ps in (0.1, 0.05):
                ref = _persim(dgm, (0.0, 1.5), (0.0, 1.5), ps, float(sigma))
                np.testing.assert_allclose(
                    rfwm.persistence_image(dgm, (0.0, 1.5), (0.0, 1.5), ps, sigma=sigma), ref, rtol=1e-9, atol=0
                )
                np.testing.assert_array_equal(
                    rfwm.persistence_image(dgm, [0.0, 1.5], np.array([0.0, 1.5]), ps, sigma=np.array(float(sigma))),
                    rfwm.persistence_image(dgm, (0.0, 1.5), (0.0, 1.5), ps, sigma=sigma),
                )
    squared = rfwm.persistence_image(dgm, (0.0, 1.5), (0.0, 1.5), 0.1, sigma=0.01, weight_params={"n": 2.0})
    np.testing.assert_allclose(
        squared, _persim(dgm, (0.0, 1.5), (0.0, 1.5), 0.1, 0.01, "persistence", {"n": 2.0}), rtol=1e-9, atol=0
    )


def test_batched_images_equal_per_window(rng):
    s = np.cumsum(rng.standard_normal(260))
    kw = dict(birth_range=(0, 4), pers_range=(0, 3), pixel_size=0.2, sigma=0.05)
    imgs = rfwm.persistence_images(s, 64, 5, 2, homology=(0, 1), stride=9, **kw)
    n_win = (260 - 64) // 9 + 1
    assert imgs.shape == (n_win, 2, 20, 15)
    for w in range(n_win):
        dg = rfwm.persistence_diagrams(rfwm.delay_embedding(s[w * 9 : w * 9 + 64], 5, 2))
        for hi in range(2):
            np.testing.assert_allclose(imgs[w, hi], rfwm.persistence_image(dg[hi], **kw), rtol=1e-12, atol=1e-15)
    multi = rfwm.persistence_images(np.c_[s, 0.5 * s], 64, 5, 2, stride=9, **kw)
    assert multi.shape == (n_win, 2, 1, 20, 15)
    np.testing.assert_allclose(multi[:, 0], imgs[:, 1:], rtol=1e-12, atol=1e-15)
    wd = rfwm.windowed_diagrams(s, 64, 5, 2, stride=9)
    assert_same_diagram(wd.diagram(3, 0, 1), _ripser(rfwm.delay_embedding(s[27:91], 5, 2))[1])
    # the fused path equals rasterising the collected diagrams, bit for bit
    from rfwm.representations.sliding_persistence import images_from_diagrams

    np.testing.assert_array_equal(imgs, images_from_diagrams(wd, (0, 1), **kw))
    ramp = dict(weight="linear_ramp", weight_params={"low": 0.0, "high": 1.0, "start": 0.0, "end": 2.0})
    np.testing.assert_allclose(
        rfwm.persistence_images(s, 64, 5, 2, homology=(0, 1), stride=9, **kw, **ramp),
        images_from_diagrams(wd, (0, 1), **kw, **ramp),
        rtol=1e-12,
        atol=0,
    )
    with pytest.raises(rfwm.InputError, match="fewer than one window"):
        rfwm.persistence_images(s[:10], 64, 5, **kw)


def test_streaming_images_equal_the_batch_call(rng):
    """StreamingPersistenceImages: the newest window per push, edge-padded at the start."""
    s = np.cumsum(rng.standard_normal((150, 3)), axis=0)
    kw = dict(birth_range=(-1, 5), pers_range=(0, 6), pixel_size=0.5, sigma=0.1)
    st = rfwm.StreamingPersistenceImages(3, 40, 4, 2, **kw)
    assert st.output_shape == (3, 2, 12, 12)
    padded = np.concatenate([np.repeat(s[:1], 39, axis=0), s])
    for t in range(150):
        got = st.push(s[t])
        ref = rfwm.persistence_images(padded[t : t + 40], 40, 4, 2, homology=(0, 1), **kw)[0]
        np.testing.assert_array_equal(got, ref)
    st.reset()
    np.testing.assert_array_equal(
        st.push(s[5]), rfwm.persistence_images(np.repeat(s[5:6], 40, axis=0), 40, 4, 2, homology=(0, 1), **kw)[0]
    )
    with pytest.raises(rfwm.InputError, match="channels"):
        st.push(np.zeros(2))
    with pytest.raises(rfwm.InputError, match="NaN"):
        st.push(np.array([0.0, np.nan, 1.0]))
    with pytest.raises(rfwm.InputError, match="too short"):
        rfwm.StreamingPersistenceImages(1, 5, 4, 2, **kw)
