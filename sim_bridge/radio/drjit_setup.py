"""Make Dr.Jit find an LLVM shared library before Mitsuba / Sionna RT are imported.

Dr.Jit's CPU backend JIT-compiles through LLVM >= 17. Debian ships it as ``libllvm19``
(``/usr/lib/<arch>/libLLVM-19.so``); the set-up script installs that package. On a
machine with an NVIDIA GPU, Sionna's CUDA variant is used instead.
"""

from __future__ import annotations

import glob
import os
import re
import shutil

from rfwm.infra.errors import InputError

MIN_LLVM_MAJOR = 17
LLVM_PACKAGE = "libllvm19"
_SEARCH_GLOBS = (
    "/usr/lib/*-linux-gnu/libLLVM-*.so*",
    "/usr/lib/*-linux-gnu/libLLVM.so.*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
)


class MissingLLVMError(InputError):
    pass


def _major(path: str) -> int:
    m = re.search(r"libLLVM(?:-|\.so\.)(\d+)", os.path.basename(path)) or re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else -1


def find_libllvm() -> str | None:
    """Path of the newest LLVM shared library with major version >= 17, or None."""
    found = sorted(
        {p for g in _SEARCH_GLOBS for p in glob.glob(g) if os.path.isfile(p)},
        key=lambda p: (_major(p), -len(p)),
        reverse=True,
    )
    for p in found:
        if _major(p) >= MIN_LLVM_MAJOR:
            return p
    return None


def has_cuda_gpu() -> bool:
    return shutil.which("nvidia-smi") is not None and os.path.exists("/dev/nvidiactl")


def ensure_drjit_llvm() -> str | None:
    """Set ``DRJIT_LIBLLVM_PATH`` if unset (must run before ``import mitsuba``).

    Returns the path used, or None on a CUDA machine without LLVM. Raises MissingLLVMError
    naming the Debian package when neither is available.
    """
    current = os.environ.get("DRJIT_LIBLLVM_PATH")
    if current and os.path.isfile(current):
        return current
    path = find_libllvm()
    if path is not None:
        os.environ["DRJIT_LIBLLVM_PATH"] = path
        return path
    if has_cuda_gpu():
        return None
    raise MissingLLVMError(
        f"Sionna RT on the CPU needs an LLVM >= {MIN_LLVM_MAJOR} shared library and none was found; "
        f"install the Debian package {LLVM_PACKAGE} (sudo apt-get install {LLVM_PACKAGE}) or set DRJIT_LIBLLVM_PATH"
    )


_imported = None


def import_sionna_rt():
    """Import ``sionna.rt`` with the right Mitsuba variant (CUDA if a GPU is present, else LLVM)."""
    global _imported
    if _imported is not None:
        return _imported
    ensure_drjit_llvm()
    import sionna.rt as rt  # picks cuda_ad_mono_polarized when a GPU works, else the LLVM variant

    _imported = rt
    return rt
