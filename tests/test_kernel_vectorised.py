"""The FFT's hot loops must compile to SIMD code. LLVM decides that per loop, silently: a
loop whose trip count LLVM can bound to <= 8 is left scalar by its cost model, and only the
machine code shows it. This compiles
the stage helpers in a fresh process and cache (cached functions keep no assembly) and
counts their packed float64 arithmetic instructions; scalar code has none. The streaming
window gather is pure data movement: its interleaved stores show as vector shuffles
(the strided per-segment passes it replaced have none)."""

import os
import platform
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import re
    import numpy as np
    from numba import njit
    from rfwm.representations import _fft_kernels as K

    first8, radix8_power = K._first8, K._radix8_power

    @njit
    def first_stage(blk, win, half_lanes, ar, ai):
        first8(blk, 0, win, half_lanes, ar, ai, 8)     # L = 64
        first8(blk, 0, win, half_lanes, ar, ai, 16)    # L = 128

    @njit
    def last_stage(ar, ai, pw, scales, tw):
        radix8_power(ar, ai, pw, scales, 8, 1, tw, tw, 0)

    blk = K._transpose_halves(256, np.float32)
    ar, ai = np.zeros(128 * K.LANES), np.zeros(128 * K.LANES)
    first_stage(blk, np.ones(128), np.array([8, 8]), ar, ai)
    last_stage(ar, ai, np.zeros(64 * K.LANES, np.float32), np.ones(64 * K.LANES), np.ones(64))
    for dt in (np.float32, np.float64):
        K.gather_window_kernel(np.zeros((5, 17, 8), dt), 0, 1, np.empty((17, 8, 3), dt))
    packed = re.compile(r"\\bv?(mul|add|sub|v?fn?m(add|sub)\\d+)pd\\b")
    shuffles = re.compile(r"\\bv(perm|shuf|unpck|blend|insert|extract)")
    for sig, cres in K.gather_window_kernel.overloads.items():
        print("gather", sig[0].dtype, len(shuffles.findall(cres.library.get_asm_str())))
    for name, disp in (("first8", first8), ("radix8_power", radix8_power)):
        for sig, cres in disp.overloads.items():
            m = [str(a) for a in sig if "Literal" in str(a)]
            asm = cres.library.get_asm_str()
            print(name, "/".join(m), len(packed.findall(asm)))
""")


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="counts x86 SIMD instructions")
def test_fft_stage_loops_compile_to_simd(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    run = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    counts = {}
    for line in run.stdout.splitlines():
        name, literals, n = line.split()
        counts[(name, literals)] = int(n)
    # both first-stage specialisations (m = 8, 16), the fused last stage of L = 64 and the
    # float32/float64 window gathers
    assert len(counts) == 5, counts
    for key, n in counts.items():
        # a vectorised radix-8 butterfly row is dozens of packed ops, a vectorised 2-5-way
        # interleave dozens of shuffles; the scalar loops have 0
        assert n >= 16, f"{key} compiled to {n} packed float64 ops / shuffles: its loop is not vectorised"
