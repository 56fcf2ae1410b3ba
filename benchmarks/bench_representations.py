"""Representation generation cost: rfwm kernels against scipy / torch / ripser / persim / giotto-ph.

Every row is measured in this one run, single-threaded (OMP/OpenBLAS/MKL/torch pinned to 1
thread), after a warm-up (numba compiled beforehand): the anchor and the rfwm call are timed
in alternating blocks of ~10 ms, so that both see the same phases of this shared, noisy
host, and each side's median is reported (:func:`paired_ms`). Every row carries a correctness check of that very case. Run: ``make bench`` or
``.venv/bin/python benchmarks/bench_representations.py [--quick]``.

The heap: by default glibc hands large freed blocks back to the kernel, so an anchor that
allocates megabytes of temporaries per call (``scipy.signal.stft`` with its padded segments:
~5 MB, ~1 400 page faults a call) pays for fresh pages on every call, and how often depends
on what the process allocated before (the thresholds adapt). The tables therefore run with a
warm heap (:func:`keep_freed_memory`: no side pays page faults), which is the anchors' best
case; the spectrogram goal row is also measured in a fresh interpreter with glibc's
defaults, the way a user's script calls ``stft``, with the page faults of each side counted.
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import ctypes  # noqa: E402
import ctypes.util  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402
import scipy.signal as ss  # noqa: E402

import rfwm  # noqa: E402

warnings.filterwarnings("ignore")


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed memory in the heap (``mallopt``: mmap threshold
    64 MiB, trim threshold 256 MiB), so that repeated calls reuse warm pages instead of
    page-faulting fresh ones. False where the C library has no ``mallopt`` (not glibc)."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"))
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    return bool(mallopt(m_mmap_threshold, 64 << 20)) and bool(mallopt(m_trim_threshold, 256 << 20))


def minor_faults_per_call(fn, n=50) -> float:
    fn()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(n):
        fn()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / n


def paired_ms(anchor, ours, min_time=0.6, block_s=0.01, ours_cycle=None):
    """Medians (ms) of ``anchor`` and ``ours``, timed in alternating blocks of ~10 ms: both
    sides see the same phases of the host, and each runs warm (the first call of every
    block, which finds the caches holding the other side's data, is not counted).

    ``ours_cycle``: ``ours`` has a periodic extra cost (a streaming push re-anchors every
    ``ours_cycle`` calls), which a median of single calls would leave out. Its blocks then
    time whole cycles, and its figure is the median over blocks of the mean per call."""

    def block_len(fn):
        t = time.perf_counter()
        fn()
        return max(3, int(block_s / max(time.perf_counter() - t, 1e-7)))

    na, no = block_len(anchor), block_len(ours)
    if ours_cycle:
        no = 1 + ours_cycle * max(1, round((no - 1) / ours_cycle))
    ta, to = [], []
    start = time.perf_counter()
    while len(ta) < 20 or len(to) < 20 or time.perf_counter() - start < min_time:
        for fn, n, ts in ((anchor, na, ta), (ours, no, to)):
            fn()
            if fn is ours and ours_cycle:
                t = time.perf_counter()
                for _ in range(n - 1):
                    fn()
                ts.append((time.perf_counter() - t) / (n - 1))
                continue
            for _ in range(n - 1):
                t = time.perf_counter()
                fn()
                ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ta)), 1e3 * float(np.median(to))


def row(case, anchor_name, t_anchor, t_ours, ok):
    print(
        f"| {case} | {anchor_name} | {t_anchor:.3f} | {t_ours:.3f} | {t_anchor / t_ours:.1f}x | {'ok' if ok else 'MISMATCH'} |",
        flush=True,
    )


def same_dgm(a, b, tol=1e-6):
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
    from conftest import assert_same_diagram

    try:
        assert_same_diagram(a, b, tol)
        return True
    except AssertionError:
        return False


def bench_spectrogram(rng, quick):
    import torch

    torch.set_num_threads(1)
    print("\n### Spectrogram: 384-channel complex64 CSI window (3x8x16), hann, hop = L/2\n")
    print("| case | anchor | anchor ms | rfwm ms | ratio | check |\n|---|---|---|---|---|---|")
    taus = (128,) if quick else (64, 128, 200)
    for tau in taus:
        for L in (64, 96, 128, 160, 200):
            if L > tau:
                continue
            x = (rng.standard_normal((384, tau)) + 1j * rng.standard_normal((384, tau))).astype(np.complex64)
            hop = L // 2
            ours = lambda: rfwm.spectrogram(x, L, hop)  # noqa: E731
            got = ours()
            ref = ss.spectrogram(x, window="hann", nperseg=L, noverlap=L - hop, detrend=False, return_onesided=False)[2]
            exact = ss.spectrogram(
                x.astype(np.complex128),
                window="hann",
                nperseg=L,
                noverlap=L - hop,
                detrend=False,
                return_onesided=False,
            )[2]
            ok = np.allclose(got, exact, rtol=1e-5, atol=0) and np.all(
                np.abs(got - ref) <= 1e-5 * ref + 1e-6 * ref.max(axis=-2, keepdims=True)
            )
            case = f"tau={tau} L={L}"
            row(
                case,
                "scipy.signal.stft (defaults)",
                *paired_ms(lambda: ss.stft(x, nperseg=L, noverlap=L - hop, return_onesided=False), ours),
                ok,
            )
            row(
                case,
                "scipy.signal.stft (same segments)",
                *paired_ms(
                    lambda: ss.stft(x, nperseg=L, noverlap=L - hop, return_onesided=False, boundary=None, padded=False),
                    ours,
                ),
                ok,
            )
            row(
                case,
                "scipy.signal.spectrogram",
                *paired_ms(
                    lambda: ss.spectrogram(
                        x, window="hann", nperseg=L, noverlap=L - hop, detrend=False, return_onesided=False
                    ),
                    ours,
                ),
                ok,
            )
            xt = torch.from_numpy(x)
            w = torch.hann_window(L)
            row(
                case,
                "torch.stft (1 thread) + abs^2",
                *paired_ms(
                    lambda: torch.stft(xt, L, hop, window=w, center=False, return_complex=True).abs() ** 2, ours
                ),
                ok,
            )
    # streaming vs recompute: the sliding DFT (default) and the bit-exact FFT path
    tau, L = 128, 64
    x = (rng.standard_normal((3, 8, 16, tau + 400)) + 1j * rng.standard_normal((3, 8, 16, tau + 400))).astype(
        np.complex64
    )
    recompute_rfwm = lambda: rfwm.spectrogram(x[..., :tau], L)  # noqa: E731
    recompute_scipy = lambda: ss.spectrogram(
        x[..., :tau],
        window="hann",
        nperseg=L,
        noverlap=L // 2,  # noqa: E731
        detrend=False,
        return_onesided=False,
        axis=-1,
    )
    for method in ("sliding", "fft"):
        st = rfwm.StreamingSpectrogram((3, 8, 16), tau, L, dtype=np.complex64, method=method)
        ok = True
        for t in range(tau + 400):  # every window of the series checked against the batch call
            out = st.push(x[..., t])
            if out is not None:
                ref = rfwm.spectrogram(x[..., t - tau + 1 : t + 1], L)
                ok &= bool(np.array_equal(out, ref) if method == "fft" else np.allclose(out, ref, rtol=1e-5, atol=0))
        k = [0]

        def push():
            st.push(x[..., k[0] % x.shape[-1]])
            k[0] += 1

        cycle = st.anchor_every if st.method == "sliding" else None  # its exact re-anchoring, amortised
        row(
            f"streaming push tau=128 L=64 ({method})",
            "recompute window (rfwm.spectrogram)",
            *paired_ms(recompute_rfwm, push, ours_cycle=cycle),
            ok,
        )
        row(
            f"streaming push tau=128 L=64 ({method})",
            "recompute window (scipy.signal.spectrogram)",
            *paired_ms(recompute_scipy, push, ours_cycle=cycle),
            ok,
        )
    # every sliding window of a series (what `rfwm spectrogram` computes): each window on its
    # own against each segment once (rfwm.sliding_spectrograms), 256 windows, stride 1
    n_win = 256
    series = np.ascontiguousarray(x[..., : tau + n_win - 1])
    for keep, label in ((0, "channel mean"), (None, "all channels")):

        def each_window():
            out = []
            for w in range(n_win):
                s = rfwm.spectrogram(series[..., w : w + tau], L)
                out.append(s if keep is None else s.reshape((-1,) + s.shape[-2:]).mean(axis=0))
            return np.stack(out)

        shared = lambda: rfwm.sliding_spectrograms(series, tau, L, keep_leading=keep)  # noqa: E731
        ok = bool(np.array_equal(shared(), each_window()))
        t_each, t_shared = paired_ms(each_window, shared, min_time=3.0)
        row(
            f"{n_win} sliding windows tau=128 L=64 stride 1, {label} (ms per window)",
            "rfwm.spectrogram per window",
            t_each / n_win,
            t_shared / n_win,
            ok,
        )


def goal_case():
    """The spectrogram goal's case: a 384-channel complex64 window, tau = 128, L = 64, and
    its two calls (``scipy.signal.stft`` with its defaults, ``rfwm.spectrogram``)."""
    rng = np.random.default_rng(0)
    x = (rng.standard_normal((384, 128)) + 1j * rng.standard_normal((384, 128))).astype(np.complex64)
    return (lambda: ss.stft(x, nperseg=64, noverlap=32, return_onesided=False)), (lambda: rfwm.spectrogram(x, 64, 32))


def goal_row(heap):
    anchor, ours = goal_case()
    t_anchor, t_ours = paired_ms(anchor, ours)
    faults = f"{minor_faults_per_call(anchor):.0f} / {minor_faults_per_call(ours):.0f}"
    print(f"| {heap} | {t_anchor:.3f} | {t_ours:.3f} | {t_anchor / t_ours:.1f}x | {faults} |", flush=True)


def bench_spectrogram_goal():
    print("\n### Spectrogram goal (tau=128, L=64, 384 channels) vs `scipy.signal.stft` defaults, by heap state\n")
    print("| heap | stft ms | rfwm ms | ratio | page faults per call (stft / rfwm) |\n|---|---|---|---|---|")
    goal_row("warm (this run: freed memory kept)")
    out = subprocess.run(
        [sys.executable, os.path.abspath(__file__), "--goal-row-fresh"], capture_output=True, text=True
    )
    print(
        out.stdout.strip() if out.returncode == 0 else f"| fresh interpreter | failed: {out.stderr.strip()[-200:]} |",
        flush=True,
    )
    bench_fft_floor()


def bench_fft_floor():
    """The goal case's 1152 segments (384 channels x 3) as one contiguous batch, transformed
    by the fastest FFT libraries at hand, one thread, FFT only (no window, no power, no
    layout): a floor for what any spectrogram of this case can cost on this machine."""
    import scipy.fft as sfft
    import torch

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    x = (rng.standard_normal((384, 128)) + 1j * rng.standard_normal((384, 128))).astype(np.complex64)
    segs = np.ascontiguousarray(np.stack([x[:, s : s + 64] for s in (0, 32, 64)], axis=1).reshape(1152, 64))
    segs128 = segs.astype(np.complex128)
    t64, t128 = torch.from_numpy(segs), torch.from_numpy(segs128)
    ours = lambda: rfwm.spectrogram(x, 64, 32)  # noqa: E731
    print("\n### The goal case against bare FFTs of its 1152 segments (FFT only, 1 thread)\n")
    print(
        "| FFT of the same segments | FFT ms | rfwm.spectrogram ms (window + FFT + power + layout) | FFT / rfwm |\n|---|---|---|---|"
    )
    for name, fn in (
        ("torch.fft.fft complex128 (MKL)", lambda: torch.fft.fft(t128, dim=1)),
        ("torch.fft.fft complex64 (MKL)", lambda: torch.fft.fft(t64, dim=1)),
        ("scipy.fft.fft complex128 (pocketfft)", lambda: sfft.fft(segs128, axis=1, workers=1)),
        ("scipy.fft.fft complex64 (pocketfft)", lambda: sfft.fft(segs, axis=1, workers=1)),
    ):
        t_fft, t_ours = paired_ms(fn, ours)
        print(f"| {name} | {t_fft:.3f} | {t_ours:.3f} | {t_fft / t_ours:.2f} |", flush=True)


def bench_persistence(rng, quick):
    import persim
    import ripser

    try:
        from gph import ripser_parallel
    except ImportError:  # giotto-ph is optional
        ripser_parallel = None
    print("\n### Persistence: window of a CSI gain series (dB), delay 1, H0+H1\n")
    print("| case | anchor | anchor ms | rfwm ms | ratio | check |\n|---|---|---|---|---|---|")
    from rfwm.synthetic import example_csi

    csi, _ = example_csi(n_steps=400, seed=7)
    gain = 10 * np.log10((np.abs(csi.astype(np.complex128)) ** 2).reshape(400, -1).mean(axis=1))
    taus = (128,) if quick else (64, 128, 200)
    for tau in taus:
        for m in (5, 10, 20, 25):
            if tau - (m - 1) < 3:
                continue
            win = gain[100 : 100 + tau]
            pts = rfwm.delay_embedding(win, m)
            got = rfwm.persistence_diagrams(pts)
            ref = ripser.ripser(pts, maxdim=1)["dgms"]
            ok = same_dgm(got[0], ref[0]) and same_dgm(got[1], ref[1])
            ours = lambda: rfwm.persistence_diagrams(pts)  # noqa: E731
            case = f"diagrams tau={tau} m={m} (N={pts.shape[0]})"
            row(case, "ripser.ripser", *paired_ms(lambda: ripser.ripser(pts, maxdim=1), ours), ok)
            if ripser_parallel is not None:
                g = ripser_parallel(pts, maxdim=1, n_threads=1)["dgms"]
                okg = ok and same_dgm(got[1], g[1], 1e-5)
                row(
                    case,
                    "giotto-ph ripser_parallel (1 thread)",
                    *paired_ms(lambda: ripser_parallel(pts, maxdim=1, n_threads=1), ours),
                    okg,
                )
            # persistence image of H1, 20x20
            h1 = got[1]
            hi = float(max((h1[:, 1] - h1[:, 0]).max(initial=0), h1[:, 0].max(initial=0))) + 1e-3
            br, pr, ps, sg = (0.0, hi), (0.0, hi), hi / 20, (hi / 20) ** 2
            pim = persim.PersistenceImager(birth_range=br, pers_range=pr, pixel_size=ps, kernel_params={"sigma": sg})
            ref_img = pim.transform(h1)
            got_img = rfwm.persistence_image(h1, br, pr, ps, sigma=sg)
            row(
                f"PI 20x20 tau={tau} m={m} ({h1.shape[0]} pts)",
                "persim.PersistenceImager.transform",
                *paired_ms(lambda: pim.transform(h1), lambda: rfwm.persistence_image(h1, br, pr, ps, sigma=sg)),
                got_img.shape == ref_img.shape and np.allclose(got_img, ref_img, rtol=1e-9, atol=0),
            )
            full_ref = lambda: pim.transform(ripser.ripser(rfwm.delay_embedding(win, m), maxdim=1)["dgms"][1])  # noqa: E731
            full = lambda: rfwm.persistence_images(
                win, tau, m, 1, birth_range=br, pers_range=pr, pixel_size=ps, sigma=sg
            )  # noqa: E731
            row(
                f"window -> PI tau={tau} m={m}",
                "ripser + persim",
                *paired_ms(full_ref, full),
                np.allclose(full()[0, 0], ref_img, rtol=1e-9, atol=1e-12),
            )


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="only tau=128")
    ap.add_argument("--goal-row-fresh", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.goal_row_fresh:  # the subprocess of bench_spectrogram_goal: glibc's defaults
        goal_row("fresh interpreter, glibc defaults")
        return
    warm = keep_freed_memory()
    rng = np.random.default_rng(0)
    print(
        f"# rfwm representation benchmark\n\n{time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} vCPU, Python {platform.python_version()}, numpy {np.__version__}; 1 thread; medians."
    )
    print(
        "Heap: "
        + ("warm (glibc keeps freed memory; see the module doc)." if warm else "the C library's defaults (no mallopt).")
    )
    bench_spectrogram(rng, args.quick)
    bench_spectrogram_goal()
    bench_persistence(rng, args.quick)


if __name__ == "__main__":
    if "--goal-row-fresh" in sys.argv:  # the fresh-interpreter row, read by the parent
        main()
    else:
        from results import capture  # benchmarks/results.py: the tables as JSON

        with capture("representations"):
            main()
