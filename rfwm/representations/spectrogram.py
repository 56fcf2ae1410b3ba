"""Spectrogram images of CSI windows (paper Sec. III-B): batch and streaming.

``spectrogram(x, L, hop)`` equals ``scipy.signal.spectrogram(x, window=window, nperseg=L,
noverlap=L-hop, detrend=False, return_onesided=numpy.isrealobj(x), axis=-1)[2]`` with
scipy's other defaults (``fs=1``, ``scaling="density"``, ``mode="psd"``): power
``|FFT(w * segment)|^2 / sum(w^2)``, one-sided bins doubled for real input, frequencies in
FFT order (two-sided) for complex input. Internally every transform runs in float64; the
result is float32 for float32/complex64 input and float64 otherwise.
"""

from __future__ import annotations

import numpy as np

from rfwm.infra.errors import InputError
from rfwm.representations import _fft_kernels as K
from rfwm.representations import _sliding_kernels as S
from rfwm.representations._memo import memoised_when_hashable
from rfwm.representations.fft_plan import fft_plan


def _plan_args(n: int):
    p = fft_plan(n)
    return (p.radix, p.sub_len, p.tw_off, p.tw_re, p.tw_im, p.dft_off, p.dft_re, p.dft_im)


@memoised_when_hashable(maxsize=128)
def _scipy_window(window, n: int) -> np.ndarray:
    from scipy.signal import get_window

    w = np.ascontiguousarray(get_window(window, n), dtype=np.float64)
    w.setflags(write=False)
    return w


def resolve_window(window, n: int) -> np.ndarray:
    """The length-``n`` window scipy would use for ``window`` (name, tuple or array)."""
    if isinstance(window, (str, tuple)):
        try:
            return _scipy_window(window, n)
        except (ValueError, TypeError) as exc:
            raise InputError(f"unknown window {window!r}: {exc}") from None
    w = np.asarray(window, dtype=np.float64)
    if w.shape != (n,):
        raise InputError(f"window array must have shape ({n},), got {w.shape}")
    return np.ascontiguousarray(w)


@memoised_when_hashable(maxsize=128)
def _window_setup(window, n: int):
    """(window (n,) float64, PSD scale 1 / sum(w^2), FFT plan arrays), set up once per
    hashable window (a name or a tuple of hashables) and per call for arrays and lists."""
    win = resolve_window(window, n)
    return win, 1.0 / float(np.dot(win, win)), _plan_args(n)


def _check_params(n_time: int, segment_length, hop) -> tuple[int, int]:
    if type(segment_length) is int and type(hop) is int and 1 <= hop <= segment_length <= n_time:
        return segment_length, hop  # the common, valid call (bool is not ``int`` here)
    if isinstance(segment_length, bool) or not isinstance(segment_length, (int, np.integer)):
        raise InputError(f"segment_length must be an integer, got {segment_length!r}")
    seg = int(segment_length)
    if seg < 1:
        raise InputError(f"segment_length must be >= 1, got {seg}")
    h = seg // 2 if hop is None else hop
    if isinstance(h, bool) or not isinstance(h, (int, np.integer)):
        raise InputError(f"hop must be an integer, got {hop!r}")
    h = max(int(h), 1) if hop is None else int(h)
    if h < 1 or h > seg:
        raise InputError(f"hop must be in 1..segment_length={seg}, got {h}")
    if n_time < seg:
        raise InputError(
            f"too few samples: segment_length={seg} needs at least {seg} samples on the last axis, got {n_time}"
        )
    return seg, h


def _out_dtype(dt: np.dtype) -> np.dtype:
    return np.dtype(np.float32) if dt in (np.float32, np.complex64, np.float16) else np.dtype(np.float64)


_INPUT_DTYPES: dict = {}


def _input_dtype_info(dt: np.dtype):
    """(dtype the kernel reads, output dtype, one-sided) for input dtype ``dt``, memoised:
    integers and float16 are read as float64."""
    info = _INPUT_DTYPES.get(dt)
    if info is None:
        if not np.issubdtype(dt, np.number) or dt.hasobject:
            raise InputError(f"spectrogram input must be numeric, got dtype {dt}")
        work = np.dtype(np.float64) if (np.issubdtype(dt, np.integer) or dt == np.float16) else dt
        info = (work, _out_dtype(work), work.kind != "c")
        _INPUT_DTYPES[dt] = info
    return info


def spectrogram(x, segment_length: int, hop: int | None = None, window="hann") -> np.ndarray:
    """PSD spectrogram of ``x`` along its last axis.

    Parameters
    ----------
    x : array (..., T), real or complex
    segment_length : L, the FFT segment length in samples
    hop : step between segments (default ``L // 2``), 1 <= hop <= L
    window : scipy window name/tuple, or an array of length L

    Returns
    -------
    (..., n_freq, n_segments) power (per unit sample rate), with ``n_freq = L//2 + 1`` for
    real input, ``L`` (FFT order) for complex input, and ``n_segments = (T - L)//hop + 1``.
    """
    x = np.asarray(x)
    if x.ndim == 0:
        raise InputError("spectrogram input must have at least one (time) axis, got a scalar")
    work_dtype, out_dtype, onesided = _input_dtype_info(x.dtype)
    seg, h = _check_params(x.shape[-1], segment_length, hop)
    if work_dtype != x.dtype:
        x = x.astype(work_dtype)
    win, scale, plan = _window_setup(window, seg)
    n_freq = seg // 2 + 1 if onesided else seg
    n_seg = (x.shape[-1] - seg) // h + 1
    lead = x.shape[:-1]
    x2 = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))
    out = np.empty((x2.shape[0], n_freq, n_seg), dtype=out_dtype)
    K.spectrogram_kernel(x2, win, h, n_freq, onesided, scale, out, *plan)
    return out.reshape(lead + (n_freq, n_seg))


class StreamingSpectrogram:
    """Spectrogram of the last ``window_length`` samples, updated one sample at a time.

    Each :meth:`push` of one sample (a vector of channels, any shape) computes the PSD of
    the newest segment only and keeps the power of every segment that can still appear in a
    window in a ring buffer. The returned array is ``spectrogram(last_window,
    segment_length, hop, window)``, shape ``channel_shape + (n_freq, n_seg)``.

    ``method`` says how the newest segment is transformed:

    * ``"sliding"``: a sliding DFT, O(L) per channel and sample: the unwindowed DFT follows
      the new sample by one rotation, and a cosine-sum window (scipy's periodic ``hann``,
      ``hamming``, ``blackman``, ...) is applied as 3-7 taps in the frequency domain. Every
      ``anchor_every`` pushes the DFT is recomputed exactly (numpy FFT), so the result
      equals the batch call to rounding: relative error ~1e-13 of the spectrum's peak
      (float64 arithmetic; tested to rtol 1e-5 for float32 output and 1e-9 for float64).
    * ``"fft"``: one windowed FFT per channel, the batch kernel itself: bit-for-bit equal
      to the batch call, any window.
    * ``"auto"`` (default): ``"sliding"`` for cosine-sum windows, else ``"fft"``.

    Parameters
    ----------
    channel_shape : shape of one sample, e.g. ``(3, 8, 16)`` or ``()`` for a scalar series
    window_length : tau, samples per window
    segment_length, hop, window : as in :func:`spectrogram`
    complex_input : complex samples (two-sided spectra) or real (one-sided)
    dtype : sample dtype (float32/complex64 give float32 output)
    method : ``"auto"``, ``"sliding"`` or ``"fft"`` (above)
    anchor_every : pushes between exact re-anchorings of the sliding DFT (each costs ~4
        pushes: a numpy FFT of the newest segment in float64; 64 amortises it to ~6 %)
    """

    METHODS = ("auto", "sliding", "fft")

    def __init__(
        self,
        channel_shape,
        window_length: int,
        segment_length: int,
        hop: int | None = None,
        window="hann",
        complex_input: bool = True,
        dtype=None,
        method: str = "auto",
        anchor_every: int = 64,
    ):
        shape = channel_shape if isinstance(channel_shape, (tuple, list)) else (channel_shape,)
        self.channel_shape = tuple(int(v) for v in shape)
        if isinstance(window_length, bool) or not isinstance(window_length, (int, np.integer)) or window_length < 1:
            raise InputError(f"window_length must be a positive integer, got {window_length!r}")
        self.window_length = int(window_length)
        self.segment_length, self.hop = _check_params(self.window_length, segment_length, hop)
        dtype = np.dtype(dtype if dtype is not None else (np.complex128 if complex_input else np.float64))
        if np.iscomplexobj(np.empty(0, dtype)) != bool(complex_input):
            raise InputError(f"dtype {dtype} does not match complex_input={complex_input}")
        self.dtype = dtype
        self.out_dtype = _out_dtype(dtype)
        self.onesided = not complex_input
        self.win = resolve_window(window, self.segment_length)
        self.scale = 1.0 / float(np.dot(self.win, self.win))
        self.n_freq = self.segment_length // 2 + 1 if self.onesided else self.segment_length
        self.n_segments = (self.window_length - self.segment_length) // self.hop + 1
        self.n_channels = int(np.prod(self.channel_shape)) if self.channel_shape else 1
        n_ring = self.window_length - self.segment_length + 1
        self._raw = np.zeros((self.n_channels, 2 * self.segment_length), dtype=dtype)
        self.n_pushed = 0
        if method not in self.METHODS:
            raise InputError(f"method must be one of {', '.join(self.METHODS)}, got {method!r}")
        taps = S.cosine_sum_taps(self.win)
        if method == "sliding" and taps is None:
            raise InputError(
                f"method='sliding' needs a cosine-sum window (hann, hamming, blackman, ...), got {window!r}"
            )
        self.method = "fft" if (method == "fft" or taps is None) else "sliding"
        if isinstance(anchor_every, bool) or not isinstance(anchor_every, (int, np.integer)) or anchor_every < 1:
            raise InputError(f"anchor_every must be a positive integer, got {anchor_every!r}")
        self.anchor_every = int(anchor_every)
        # segment powers, rounded once to the output dtype (as the batch kernel rounds them)
        self._seg_ring = np.zeros((n_ring, self.n_channels, self.n_freq), dtype=self.out_dtype)
        if self.method == "fft":
            self._plan = _plan_args(self.segment_length)
            self._bufs = K.streaming_buffers(
                self.segment_length, self.n_freq, self.onesided, self.scale, self.win, self._seg_ring
            )
        if self.method == "sliding":
            L = self.segment_length
            self._tap_off, self._tap_a = taps
            self._pad = int(np.abs(self._tap_off).max())
            k = np.arange(L)
            self._rot_re = np.cos(2 * np.pi * k / L)
            self._rot_im = np.sin(2 * np.pi * k / L)
            self._xr = np.zeros((L + 2 * self._pad, self.n_channels))
            self._xi = np.zeros((L + 2 * self._pad, self.n_channels))
            self._d = np.zeros((2, self.n_channels))
            self._pw = np.empty((self.n_freq, self.n_channels), dtype=self.out_dtype)  # newest powers, bin-major
            # scale per bin, one-sided bins doubled (x * s * 2 == x * (2 s) exactly)
            self._bin_scale = np.full(self.n_freq, self.scale)
            if self.onesided:
                self._bin_scale[1 : self.n_freq - 1 if L % 2 == 0 else self.n_freq] *= 2.0

    @property
    def ready(self) -> bool:
        """True once ``window_length`` samples have been pushed."""
        return self.n_pushed >= self.window_length

    @property
    def output_shape(self) -> tuple[int, ...]:
        return self.channel_shape + (self.n_freq, self.n_segments)

    def reset(self) -> None:
        self._raw[:] = 0
        self._seg_ring[:] = 0
        self.n_pushed = 0
        if self.method == "sliding":
            self._xr[:] = 0
            self._xi[:] = 0

    def push(self, sample) -> np.ndarray | None:
        """Add one sample; return the window's spectrogram, or ``None`` until :attr:`ready`."""
        s = np.asarray(sample)
        if s.shape != self.channel_shape:
            raise InputError(f"sample must have shape {self.channel_shape}, got {s.shape}")
        if self.onesided and np.iscomplexobj(s):
            raise InputError("complex sample pushed into a real-input StreamingSpectrogram")
        flat = np.ascontiguousarray(s.reshape(-1), dtype=self.dtype)
        L = self.segment_length
        t = self.n_pushed  # absolute index of this sample
        pos = t % L
        n_ring = self._seg_ring.shape[0]
        slot = ((t - L + 1) % n_ring) if t >= L - 1 else -1
        if self.method == "fft":
            if not np.all(np.isfinite(flat)):
                raise InputError("sample contains NaN/Inf")
            K.streaming_push_kernel(flat, self._raw, pos, self.n_freq, self._seg_ring, slot, self._bufs, *self._plan)
        else:
            anchor = slot >= 0 and (t - L + 1) % self.anchor_every == 0
            if (
                S.sliding_push_kernel(
                    flat,
                    self._raw,
                    pos,
                    self._xr,
                    self._xi,
                    self._pad,
                    self._rot_re,
                    self._rot_im,
                    slot >= 0 and not anchor,
                    self._tap_off,
                    self._tap_a,
                    self._bin_scale,
                    self._seg_ring,
                    slot,
                    self._d,
                    self._pw,
                )
                < 0
            ):
                raise InputError("sample contains NaN/Inf")
            if anchor:  # exact DFT of the newest L samples, raw[:, pos+1 : pos+1+L], in float64
                spec = np.fft.fft(self._raw[:, pos + 1 : pos + 1 + L].astype(np.complex128), axis=1)
                S.anchored_power_kernel(
                    spec,
                    self._xr,
                    self._xi,
                    self._pad,
                    self._tap_off,
                    self._tap_a,
                    self._bin_scale,
                    self._seg_ring,
                    slot,
                    self._pw,
                )
        self.n_pushed += 1
        if not self.ready:
            return None
        out = np.empty((self.n_channels, self.n_freq, self.n_segments), dtype=self.out_dtype)
        first_start = self.n_pushed - self.window_length
        K.gather_window_kernel(self._seg_ring, first_start, self.hop, out)
        return out.reshape(self.output_shape)
