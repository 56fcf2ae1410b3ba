#!/usr/bin/env bash
# Idempotent set-up used by `make test` and `make demo` on a fresh Debian machine:
# Debian packages, the .venv, torch (CPU build, pinned) first, then the pinned rest.
set -euo pipefail
cd "$(dirname "$0")/.."

DEB_PACKAGES=(libllvm19)   # Dr.Jit (Sionna RT) needs an LLVM >= 17 shared library on CPU
missing=()
for pkg in "${DEB_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ]; then
    echo "setup: installing Debian packages: ${missing[*]}"
    SUDO=""
    [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv"
    "$PYTHON" -m venv .venv
fi
PIP=(.venv/bin/python -m pip install -q --disable-pip-version-check)
"${PIP[@]}" --upgrade "pip>=24" "setuptools>=68" wheel
# torch first and pinned: a bare `torch` would pull a multi-GB CUDA build.
.venv/bin/python -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '2.13.0')" 2>/dev/null \
    || "${PIP[@]}" torch==2.13.0
"${PIP[@]}" -r requirements.txt
"${PIP[@]}" --no-deps --no-build-isolation -e .
# compile and cache every numba kernel and the NR link's lookup tables (seconds when already warm)
.venv/bin/rfwm warmup
echo "setup: ok ($(.venv/bin/python --version))"
