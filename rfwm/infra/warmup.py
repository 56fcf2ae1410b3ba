"""Compile and cache every numba kernel once, so that later commands start at once.

numba compiles a kernel the first time it is called with new argument types and caches the
machine code (``cache=True``) in the source-keyed directory of :mod:`rfwm.infra.numba_cache`.
:func:`warmup` calls every kernel with the types the commands use, through the commands'
own code on tiny inputs:

* the representations: the spectrogram of complex (T, 3, 8, 16) CSI with every ``--reduce``
  and of a real series, the persistence images of the total and per-AP gain and of a raw
  series (H0 and H1);
* a few closed-loop steps of every controller (the proposed one with each W-JEPA
  representation, with and without the imagination thread), on a coarse-grid atlas of the
  built-in yard that is ray traced once and cached (~80 nodes);
* the road projection and the atlas lookup (inside the loop);
* the library's streaming spectrogram and persistence images, Rips diagrams of a point
  cloud and a persistence image of a diagram (``rfwm.StreamingSpectrogram``, ...).

It then counts the dispatchers of every loaded ``rfwm`` module: ``uncompiled`` lists any
kernel no step reached (helpers only called from other kernels are compiled into their
callers and not listed). ``rfwm warmup`` runs it (``make demo`` and ``make test`` after the
set-up); run again after an upgrade or an edit of the sources (a new cache directory).

Example::

    report = warmup(progress=print)
    report["kernels"], report["uncompiled"], report["seconds"]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

WARMUP_SPACING_M = 1.0  # atlas grid of the warm-up loops: kernels compile per type, not per size
WARMUP_STEPS = 4  # closed-loop steps per controller
LOOP_CASES = (  # (controller, W-JEPA representation, imagination thread)
    ("proposed", "csi", True),
    ("proposed", "spectrogram", True),
    ("proposed", "pi", True),
    ("proposed", "csi", False),
    ("always", "csi", True),
    ("dqn", "csi", True),
    ("pid", "csi", True),
    ("vit", "csi", True),
)


def warmup(
    *, progress: Callable[[str], None] | None = None, atlas_progress: Callable[[int, int], None] | None = None
) -> dict:
    """Compile every kernel (see the module docstring). ``progress(text)`` before each stage;
    ``atlas_progress(done, total)`` while the warm-up atlas is ray traced (first time only).
    Returns ``cache_dir`` (numba's), ``stages`` (name -> seconds), ``kernels`` (dispatchers
    found), ``compiled``, ``uncompiled`` (their names) and ``seconds``."""
    from rfwm.infra.numba_cache import configure

    configure()
    say = progress or (lambda text: None)
    t0 = time.perf_counter()
    stages = {}
    with tempfile.TemporaryDirectory(prefix="rfwm-warmup-") as tmp:
        root = Path(tmp)
        for name, step in (
            ("representations", lambda: _representations(root)),
            ("library", _library),
            ("closed loop", lambda: _closed_loops(root, say, atlas_progress)),
        ):
            say(f"warm-up: {name}")
            t = time.perf_counter()
            step()
            stages[name] = time.perf_counter() - t
    kernels = dispatchers()
    inner = called_from_kernels(kernels)
    uncompiled = sorted(name for name, d in kernels.items() if not d.signatures and name not in inner)
    import os

    return {
        "cache_dir": os.environ.get("NUMBA_CACHE_DIR"),
        "stages": stages,
        "kernels": len(kernels),
        "compiled": len(kernels) - len(uncompiled),
        "uncompiled": uncompiled,
        "seconds": time.perf_counter() - t0,
    }


def _representations(root: Path) -> None:
    """Spectrograms and persistence images through the commands' run functions."""
    from rfwm.experiments.representations import (
        ExampleCSISpec,
        PersistenceImageSpec,
        SpectrogramSpec,
        example_csi_file,
        persistence_image_file,
        spectrogram_file,
    )

    csi = root / "csi.npz"
    example_csi_file(ExampleCSISpec(steps=160, seed=0), csi)
    series = root / "series.npy"
    np.save(series, np.sin(np.linspace(0.0, 40.0, 160)) + 0.01 * np.arange(160))
    for reduce in ("all", "ap", "none"):
        spectrogram_file(SpectrogramSpec(window_length=64, segment_length=16, reduce=reduce), csi, root / "s.npy")
    spectrogram_file(SpectrogramSpec(window_length=64, segment_length=16), series, root / "s.npy")
    for kind, path in (("gain-db", csi), ("gain-db-ap", csi), ("amplitude", csi), ("raw", series)):
        spec = PersistenceImageSpec(window_length=48, dim=4, stride=16, homology=(0, 1), series=kind)
        persistence_image_file(spec, path, root / "p.npy")


def _library() -> None:
    """The representations' library entry points the commands do not call."""
    import rfwm.representations as R

    rng = np.random.default_rng(0)
    for method in ("sliding", "fft"):
        stream = R.StreamingSpectrogram((3, 8), window_length=32, segment_length=8, method=method)
        for _ in range(40):
            stream.push((rng.standard_normal((3, 8)) + 1j * rng.standard_normal((3, 8))).astype(np.complex64))
        real = R.StreamingSpectrogram((2,), window_length=32, segment_length=8, complex_input=False, method=method)
        for _ in range(40):
            real.push(rng.standard_normal(2))
    R.spectrogram(rng.standard_normal((2, 64)), segment_length=16)
    diagrams = R.persistence_diagrams(rng.standard_normal((30, 3)))
    R.persistence_image(diagrams[1], (0.0, 2.0), (0.0, 2.0), 0.1)
    series = rng.standard_normal(120)
    R.persistence_images(series, 40, 3, birth_range=(-3.0, 3.0), pers_range=(0.0, 3.0), pixel_size=0.3, homology=(0, 1))
    pi = R.StreamingPersistenceImages(
        1, 40, 3, birth_range=(-3.0, 3.0), pers_range=(0.0, 3.0), pixel_size=0.3, homology=(0, 1)
    )
    for v in series[:45]:
        pi.push(np.array([v]))


def _closed_loops(root: Path, say: Callable[[str], None], atlas_progress) -> None:
    """A few steps of every controller on the coarse warm-up atlas."""
    from rfwm.experiments.closed_loop import ClosedLoopSpec, run_closed_loop

    for i, (controller, repr_, overlap) in enumerate(LOOP_CASES):
        say(f"warm-up: closed loop {controller}" + (f" ({repr_})" if controller == "proposed" else ""))
        spec = ClosedLoopSpec(
            scenario="E1",
            controller=controller,
            repr=repr_,
            max_steps=WARMUP_STEPS,
            spacing=WARMUP_SPACING_M,
            overlap=overlap,
        )
        run_closed_loop(spec, root / f"loop{i}", atlas_progress=atlas_progress)


def called_from_kernels(kernels: dict) -> set[str]:
    """Names of the dispatchers another kernel's code refers to (compiled into that caller)."""
    inner = set()
    for name, d in kernels.items():
        module = name.rsplit(".", 1)[0]
        for ref in d.py_func.__code__.co_names:
            if f"{module}.{ref}" in kernels and f"{module}.{ref}" != name:
                inner.add(f"{module}.{ref}")
    return inner


def dispatchers() -> dict:
    """``module.name`` -> numba dispatcher, for every kernel of the loaded ``rfwm`` modules."""
    from numba.core.registry import CPUDispatcher

    found = {}
    for mod_name, mod in list(sys.modules.items()):
        if mod is None or not mod_name.startswith("rfwm"):
            continue
        for name, obj in list(vars(mod).items()):
            if isinstance(obj, CPUDispatcher) and getattr(obj, "__module__", mod_name) == mod_name:
                found[f"{mod_name}.{name}"] = obj
    return found
