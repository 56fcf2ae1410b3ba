import numpy as np
import pytest
import scipy.signal as ss
from hypothesis import given, settings
from hypothesis import strategies as st

import rfwm
from rfwm.representations.fft_plan import factorize


def scipy_ref(x, L, hop, window="hann"):
    return ss.spectrogram(
        x, window=window, nperseg=L, noverlap=L - hop, detrend=False, return_onesided=np.isrealobj(x), axis=-1
    )[2]


def _signal(rng, shape, dtype):
    x = rng.standard_normal(shape)
    if np.iscomplexobj(np.empty(0, dtype)):
        x = x + 1j * rng.standard_normal(shape)
    return x.astype(dtype)


def _check(got, x, L, hop, window="hann", noise_floor=0.0):
    """rtol 1e-10 (float64) against scipy. ``noise_floor`` (relative to each segment's peak)
    is only for structured signals whose empty bins are pure float64 rounding noise
    (~1e-16 of the peak) in both implementations, where no relative tolerance can hold."""
    ref = scipy_ref(x, L, hop, window)
    assert got.shape == ref.shape and got.dtype == ref.dtype
    if x.dtype in (np.float64, np.complex128):
        atol = noise_floor * ref.max(axis=-2, keepdims=True)
        assert np.all(np.abs(got - ref) <= 1e-10 * np.abs(ref) + atol), np.max(np.abs(got - ref) / np.abs(ref))
    else:
        # scipy's own float32 FFT is off by up to ~1e-4 relative in near-zero bins; compare
        # against the exact (float64) reference at rtol 1e-5, and against scipy's float32
        # result at rtol 1e-5 plus that float32 noise floor (1e-6 of the segment's peak).
        exact = scipy_ref(x.astype(np.complex128 if np.iscomplexobj(x) else np.float64), L, hop, window)
        np.testing.assert_allclose(got, exact, rtol=1e-5, atol=0)
        floor = 1e-6 * ref.max(axis=-2, keepdims=True)
        assert np.all(np.abs(got - ref) <= 1e-5 * np.abs(ref) + floor)


@pytest.mark.parametrize("dtype", [np.float64, np.complex128, np.float32, np.complex64])
def test_every_segment_length_and_hop(dtype, rng):
    for L in range(4, 257):
        hops = {1, 2, L // 2, L // 3 or 1, L - 1, L, int(rng.integers(1, L + 1))}
        for hop in sorted(hops):
            T = L + int(rng.integers(0, 2 * hop + 3))
            x = _signal(rng, (2, T), dtype)
            _check(rfwm.spectrogram(x, L, hop), x, L, hop)


@settings(max_examples=60, deadline=None)
@given(L=st.integers(4, 256), data=st.data(), complex_=st.booleans(), lead=st.sampled_from([(), (3,), (2, 2)]))
def test_property_matches_scipy(L, data, complex_, lead):
    hop = data.draw(st.integers(1, L))
    T = data.draw(st.integers(L, L + 3 * hop))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    x = _signal(rng, lead + (T,), np.complex128 if complex_ else np.float64)
    _check(rfwm.spectrogram(x, L, hop), x, L, hop)


def test_default_hop_windows_and_structured_inputs(rng):
    t = np.arange(300)
    tone = np.exp(2j * np.pi * 0.1 * t)
    for x in (tone, np.ones(300), np.zeros(300), np.cos(0.3 * t), (t % 7).astype(np.float64)):
        _check(rfwm.spectrogram(x, 64), x, 64, 32, noise_floor=1e-13)
    x = rng.standard_normal((4, 200))
    for w in ("hamming", "boxcar", ("tukey", 0.3), "blackman"):
        _check(rfwm.spectrogram(x, 50, 10, window=w), x, 50, 10, w)
    # a tone lands in its bin
    s = rfwm.spectrogram(tone, 100, 50)
    assert np.argmax(s[:, 0]) == 10


def test_window_forms_and_repeated_calls(rng):
    """Named windows are set up once and cached: repeated calls, and every other form of
    window (tuple, unhashable tuple, array), give scipy's result."""
    x = rng.standard_normal((3, 120)) + 1j * rng.standard_normal((3, 120))
    for _ in range(3):
        _check(rfwm.spectrogram(x, 32, 8), x, 32, 8)
        _check(rfwm.spectrogram(x, 32, 8, window="hamming"), x, 32, 8, "hamming")
    for w in (("general_cosine", (0.5, 0.5)), ("general_cosine", [0.54, 0.46]), ss.get_window("bohman", 32)):
        _check(rfwm.spectrogram(x, 32, 8, window=w), x, 32, 8, w)
    with pytest.raises(rfwm.InputError, match="unknown window"):
        rfwm.spectrogram(x, 32, 8, window="no-such-window")
    with pytest.raises(rfwm.InputError, match="shape"):
        rfwm.spectrogram(x, 32, 8, window=np.ones(31))


def test_each_input_dtype(rng):
    """Every numeric dtype, also after the per-dtype set-up is memoised (second pass)."""
    base = rng.integers(-4, 5, size=(2, 96))
    for _ in range(2):
        for dt, out_dt in (
            (np.int8, np.float64),
            (np.uint16, np.float64),
            (np.int64, np.float64),
            (np.float16, np.float64),
            (np.float32, np.float32),
            (np.float64, np.float64),
            (np.complex64, np.float32),
            (np.complex128, np.float64),
        ):
            x = base.astype(dt)
            got = rfwm.spectrogram(x, 32)
            assert got.dtype == out_dt
            ref_in = x.astype(np.complex128 if np.iscomplexobj(x) else np.float64)
            np.testing.assert_allclose(
                got,
                scipy_ref(ref_in, 32, 16),
                rtol=1e-5 if out_dt == np.float32 else 1e-10,
                atol=1e-12 * float(scipy_ref(ref_in, 32, 16).max()),
            )
        for bad in (np.array([True, False] * 40), np.array(["a"] * 80), np.array([object()] * 80)):
            with pytest.raises(rfwm.InputError, match="numeric"):
                rfwm.spectrogram(bad, 16)


def test_integer_input_and_csi_shape(rng):
    x = rng.integers(-5, 5, size=(3, 8, 16, 128))
    got = rfwm.spectrogram(x, 64)
    assert got.shape == (3, 8, 16, 33, 3)
    np.testing.assert_allclose(got, scipy_ref(x.astype(float), 64, 32), rtol=1e-10)


def test_factorization_covers_lengths():
    for n in range(1, 300):
        f = factorize(n)
        assert int(np.prod(f)) == n


@pytest.mark.parametrize(
    "args, match",
    [
        ((np.zeros(10), 16), "too few samples"),
        ((np.zeros(100), 16, 0), "hop must be in"),
        ((np.zeros(100), 16, 17), "hop must be in"),
        ((np.zeros(100), 0), "segment_length must be >= 1"),
        ((np.zeros(100), 2.5), "segment_length must be an integer"),
        ((np.zeros(100), True), "segment_length must be an integer"),
        ((np.zeros(100), 16, True), "hop must be an integer"),
        ((np.zeros(100), 16, 4.0), "hop must be an integer"),
        ((np.zeros(100), np.int64(16), np.int32(4)), None),
        ((np.array(["a", "b"]), 1), "numeric"),
        ((np.float64(1.0), 1), "at least one"),
    ],
)
def test_bad_arguments(args, match):
    if match is None:  # numpy integers are accepted as lengths
        np.testing.assert_array_equal(rfwm.spectrogram(*args), rfwm.spectrogram(args[0], int(args[1]), int(args[2])))
        return
    with pytest.raises(rfwm.InputError, match=match):
        rfwm.spectrogram(*args)


def _streaming_tolerance(dtype):
    """The sliding DFT's documented accuracy against the batch call."""
    return 1e-5 if dtype in (np.float32, np.complex64) else 1e-9


@pytest.mark.parametrize("method", ["fft", "auto"])
@pytest.mark.parametrize(
    "complex_input, dtype, tau, L, hop",
    [
        (True, np.complex64, 128, 64, None),
        (True, np.complex128, 40, 12, 5),
        (False, np.float64, 50, 16, 3),
        (False, np.float32, 33, 33, 1),
        (True, np.complex128, 20, 7, 7),
        (False, np.float64, 30, 9, 2),
        # 4 and 5 segments: the window gather's other literal interleaves (1, 2, 3 above)
        (True, np.complex64, 40, 16, 8),
        (False, np.float32, 44, 12, 8),
    ],
)
def test_streaming_equals_batch(complex_input, dtype, tau, L, hop, method, rng):
    shape = (3, 4)
    T = tau + 60
    x = _signal(rng, shape + (T,), dtype if complex_input else dtype)
    st_ = rfwm.StreamingSpectrogram(shape, tau, L, hop, complex_input=complex_input, dtype=dtype, method=method)
    assert st_.method == ("fft" if method == "fft" else "sliding")
    for t in range(T):
        out = st_.push(x[..., t])
        if t < tau - 1:
            assert out is None and not st_.ready
        else:
            ref = rfwm.spectrogram(x[..., t - tau + 1 : t + 1], L, hop)
            assert out.shape == st_.output_shape and out.dtype == ref.dtype
            if method == "fft":
                np.testing.assert_array_equal(out, ref)  # the batch kernel itself: bit for bit
            else:
                np.testing.assert_allclose(out, ref, rtol=_streaming_tolerance(dtype), atol=0)


@pytest.mark.parametrize("window", ["hann", "hamming", "blackman", ("general_cosine", (0.4, 0.3, 0.2, 0.1))])
def test_sliding_dft_cosine_windows_and_long_streams(window, rng):
    """Cosine-sum windows take the sliding DFT; after thousands of pushes (drift between
    re-anchorings) the window still equals the batch call, also with anchoring rarely."""
    L, tau, T = 16, 40, 3000
    x = _signal(rng, (5, T), np.complex128)
    for anchor_every in (16, 1000):
        st_ = rfwm.StreamingSpectrogram((5,), tau, L, 4, window=window, anchor_every=anchor_every)
        assert st_.method == "sliding"
        for t in range(T):
            out = st_.push(x[:, t])
            if t >= tau - 1 and (t % 97 == 0 or t == T - 1):
                ref = rfwm.spectrogram(x[:, t - tau + 1 : t + 1], L, 4, window=window)
                np.testing.assert_allclose(out, ref, rtol=1e-9, atol=0)


def test_sliding_dft_falls_back_for_other_windows(rng):
    """Windows that are not short cosine sums use the exact FFT path; asking for the
    sliding DFT with one is an error; a rejected NaN sample leaves the state untouched."""
    for window in (("tukey", 0.5), "triang", ("kaiser", 4.0), np.linspace(0.1, 1.0, 32)):
        st_ = rfwm.StreamingSpectrogram((2,), 48, 32, window=window)
        assert st_.method == "fft"
        with pytest.raises(rfwm.InputError, match="cosine-sum"):
            rfwm.StreamingSpectrogram((2,), 48, 32, window=window, method="sliding")
    with pytest.raises(rfwm.InputError, match="method"):
        rfwm.StreamingSpectrogram((2,), 24, 8, method="dft")
    with pytest.raises(rfwm.InputError, match="anchor_every"):
        rfwm.StreamingSpectrogram((2,), 24, 8, anchor_every=0)
    x = _signal(rng, (2, 80), np.complex128)
    st_ = rfwm.StreamingSpectrogram((2,), 24, 8)
    for t in range(80):
        if t == 50:
            with pytest.raises(rfwm.InputError, match="NaN"):
                st_.push(np.array([np.nan, 1.0]))
        out = st_.push(x[:, t])
    np.testing.assert_allclose(out, rfwm.spectrogram(x[:, -24:], 8), rtol=1e-9, atol=0)


def test_streaming_rejects_bad_samples():
    st_ = rfwm.StreamingSpectrogram((2,), 16, 8)
    with pytest.raises(rfwm.InputError, match="shape"):
        st_.push(np.zeros(3))
    with pytest.raises(rfwm.InputError, match="NaN"):
        st_.push(np.array([np.nan, 0]))
    with pytest.raises(rfwm.InputError, match="segment_length"):
        rfwm.StreamingSpectrogram((2,), 8, 16)
    real = rfwm.StreamingSpectrogram((), 16, 8, complex_input=False)
    with pytest.raises(rfwm.InputError, match="complex sample"):
        real.push(np.complex128(1j))


def test_many_lane_blocks(rng):
    """384 CSI channels x several segments: many 16-lane blocks, partial last block."""
    for shape, L, hop in (((384, 128), 64, 32), ((3, 8, 16, 200), 96, 48), ((7, 130), 10, 3)):
        x = _signal(rng, shape, np.complex128)
        _check(rfwm.spectrogram(x, L, hop), x, L, hop)
        xr = _signal(rng, shape, np.float64)
        _check(rfwm.spectrogram(xr, L, hop), xr, L, hop)


def test_long_series_span_several_transpose_chunks(rng):
    """More segments than one transposed chunk holds (the kernel transposes ~1024 samples of
    a channel block at a time): chunk edges, a partial lane block, real and complex input."""
    for shape, L, hop in (((17, 4000), 16, 1), ((2, 3000), 256, 3), ((5, 2500), 64, 7)):
        for dtype in (np.complex128, np.float64, np.complex64):
            x = _signal(rng, shape, dtype)
            _check(rfwm.spectrogram(x, L, hop), x, L, hop)


def _window_by_window(x, tau, L, hop, stride, keep):
    """The oracle: every window as its own spectrogram call, then the channel mean."""
    out = []
    for w in range((x.shape[-1] - tau) // stride + 1):
        s = rfwm.spectrogram(x[..., w * stride : w * stride + tau], L, hop)
        if keep is not None and s.ndim - 2 > keep:
            s = s.reshape(s.shape[:keep] + (-1,) + s.shape[-2:]).mean(axis=keep)
        out.append(s)
    return np.stack(out)


@pytest.mark.parametrize(
    "shape, dtype",
    [
        ((3, 8, 16), np.complex64),
        ((3, 4, 2), np.complex128),
        ((5,), np.float32),
        ((), np.float64),
        ((2, 7), np.complex64),
        ((3, 1), np.int16),
    ],
)
def test_sliding_spectrograms_equal_each_window_to_the_bit(shape, dtype, rng):
    x = rng.standard_normal(shape + (400,)) * 100
    if np.dtype(dtype).kind == "c":
        x = x + 1j * rng.standard_normal(shape + (400,))
    x = x.astype(dtype)
    # shared segments (stride | hop, gcd(stride, hop) > 1, hop = L) and one call per window
    # (stride 5 against hop 7 shares nothing), a single window, stride longer than a window
    cases = [
        (128, 64, None, 1),
        (128, 64, 32, 4),
        (128, 64, 32, 6),
        (100, 30, 7, 5),
        (64, 16, 16, 1),
        (400, 64, 32, 1),
        (128, 64, 32, 200),
        (50, 8, 3, 2),
    ]
    for tau, L, hop, stride in cases:
        for keep in (None, 0, 1, 2):
            if keep is not None and keep > len(shape):
                continue
            got = rfwm.sliding_spectrograms(x, tau, L, hop, stride, keep_leading=keep)
            ref = _window_by_window(x, tau, L, L // 2 if hop is None else hop, stride, keep)
            assert got.shape == ref.shape and got.dtype == ref.dtype, (tau, L, hop, stride, keep)
            np.testing.assert_array_equal(got, ref, err_msg=str((tau, L, hop, stride, keep)))


def test_sliding_spectrograms_chunks_and_progress(rng, monkeypatch):
    """Chunks of a few windows (a tiny chunk budget) give the same result; progress reaches
    the window count and never goes back."""
    from rfwm.representations import sliding_spectrogram as SW

    x = _signal(rng, (6, 300), np.complex64)
    whole = rfwm.sliding_spectrograms(x, 64, 32, stride=2)
    monkeypatch.setattr(SW, "_CHUNK_BYTES", 6 * 32 * 4 * 20)  # 20 segments a chunk
    seen = []
    np.testing.assert_array_equal(rfwm.sliding_spectrograms(x, 64, 32, stride=2, progress=seen.append), whole)
    assert seen[-1] == whole.shape[0] and seen == sorted(seen) and len(seen) > 5
    for stride in (7, 300):  # one call per window; a single window
        seen = []
        got = rfwm.sliding_spectrograms(x[:, :230], 64, 32, stride=stride, progress=seen.append)
        assert seen[0] == 1 and seen[-1] == got.shape[0] and seen == sorted(seen)
    np.testing.assert_array_equal(whole, _window_by_window(x, 64, 32, 16, 2, None))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(x=np.zeros((2, 50)), window_length=64, segment_length=16), "too few samples"),
        (dict(x=np.zeros((2, 100)), window_length=64, segment_length=80), "must not exceed window_length 64"),
        (dict(x=np.zeros((2, 100)), window_length=0, segment_length=16), "window_length must be >= 1"),
        (dict(x=np.zeros((2, 100)), window_length=64, segment_length=16, stride=0), "stride must be >= 1"),
        (dict(x=np.zeros((2, 100)), window_length=64, segment_length=16, stride=1.5), "stride must be an integer"),
        (dict(x=np.zeros((2, 100)), window_length=64, segment_length=16, hop=17), "hop must be in"),
        (dict(x=np.zeros((2, 100)), window_length=64, segment_length=16, keep_leading=2), "keep_leading"),
        (dict(x=np.zeros((2, 100)), window_length=64, segment_length=16, keep_leading=-1), "keep_leading"),
        (dict(x=np.float64(1.0), window_length=1, segment_length=1), "at least one"),
        (dict(x=np.array(["a"] * 100), window_length=64, segment_length=16), "numeric"),
    ],
)
def test_sliding_spectrograms_bad_arguments(kwargs, match):
    with pytest.raises(rfwm.InputError, match=match):
        rfwm.sliding_spectrograms(**kwargs)


def test_gather_windows_kernel_equals_numpy(rng):
    """The window gather against NumPy fancy indexing: 1-7 segments (the literal-count
    branches and the general loop), a row count past one row block, float32 and float64."""
    from rfwm.representations.sliding_spectrogram import _ROW_BLOCK, gather_windows_kernel

    for n_seg in range(1, 8):
        for n_rows, col_stride, seg_stride, dtype in (
            (_ROW_BLOCK + 37, 1, 3, np.float32),
            (5, 2, 1, np.float64),
            (2 * _ROW_BLOCK, 3, 2, np.float32),
        ):
            n_win = 11
            n_col = (n_win - 1) * col_stride + (n_seg - 1) * seg_stride + 1
            segs = rng.standard_normal((n_rows, n_col)).astype(dtype)
            out = np.full((n_win, n_rows, n_seg), np.nan, dtype)
            gather_windows_kernel(segs, col_stride, seg_stride, out)
            idx = np.arange(n_win)[:, None] * col_stride + np.arange(n_seg)[None, :] * seg_stride
            np.testing.assert_array_equal(out, np.moveaxis(segs[:, idx], 1, 0))
