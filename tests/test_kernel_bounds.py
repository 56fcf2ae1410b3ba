"""The numba FFT kernels index hand-sized scratch buffers, and their hot helpers run without
reference counting (``_nrt=False``); numba checks no bounds by default, so a buffer sized
one bin short corrupts the heap silently. This runs every kernel path once (batch,
streaming FFT and sliding DFT) with ``NUMBA_BOUNDSCHECK=1`` (a fresh process and cache:
the checks are compiled in), where any out-of-range index raises. It compiles at
``NUMBA_OPT=0``: the checks are inserted when numba lowers each index, before LLVM
optimises, so they are the same at any level, and unoptimised compilation takes ~80 s here
instead of ~190 s."""

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import numpy as np
    import rfwm
    rng = np.random.default_rng(0)
    # common lengths (fixed stage sequences, the fused L=64 stage), radix-8-first and other
    # generic lengths; real (one-sided) and complex; a partial lane block (17 channels)
    for L in (4, 8, 12, 16, 32, 48, 64, 96, 100, 128, 160, 192, 200, 256):
        for dt in (np.complex64, np.float64):
            x = rng.standard_normal((17, L + 70)).astype(dt)
            if np.iscomplexobj(x):
                x = (x + 1j * rng.standard_normal(x.shape)).astype(dt)
            rfwm.spectrogram(x, L, max(1, L // 3))
        stream = rfwm.StreamingSpectrogram((17,), L + 8, L, dtype=np.complex64, method="fft")
        for t in range(L + 12):
            stream.push((rng.standard_normal(17) + 1j * rng.standard_normal(17)).astype(np.complex64))
    # the sliding DFT (complex two-sided and real one-sided; windows of 1-5 segments and more)
    for L, tau, dt in ((8, 40, np.complex64), (64, 128, np.complex128), (16, 40, np.float64), (12, 120, np.float32)):
        cplx = np.dtype(dt).kind == "c"
        stream = rfwm.StreamingSpectrogram((17,), tau, L, dtype=dt, complex_input=cplx, method="sliding",
                                           anchor_every=5)
        for t in range(tau + 12):
            v = rng.standard_normal(17)
            stream.push((v + 1j * rng.standard_normal(17) if cplx else v).astype(dt))
    # more segments than one transposed chunk holds
    rfwm.spectrogram(rng.standard_normal((17, 1500)).astype(np.complex64), 16, 1)
    print("ok")
""")


@pytest.mark.slow
def test_fft_kernels_stay_in_bounds(tmp_path):
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_OPT="0", NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    run = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=1200)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-3000:]
