"""The built wheel installs only the ``rfwm`` namespace and runs outside the checkout.

The wheel is built from this checkout and installed, without dependencies, into a fresh
virtual environment whose only other import path is the dependencies of the test
environment. From a working directory outside the checkout, ``rfwm closed-loop`` then finds
the shipped C-JEPA and W-JEPA models through the model registry (package data) alone.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(ROOT)],
        check=True,
        cwd=out,
    )
    (path,) = out.glob("rfwm-*.whl")
    return path


@pytest.fixture(scope="module")
def fresh_env(wheel, tmp_path_factory) -> Path:
    """A new venv with the wheel installed; dependencies come from this interpreter's
    site-packages through a path file (not processed for its own .pth files, so the
    checkout's editable install stays invisible)."""
    env_dir = tmp_path_factory.mktemp("venv") / "fresh"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    python = env_dir / "bin" / "python"
    site = Path(
        subprocess.check_output(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True
        ).strip()
    )
    (site / "_test_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(
        [
            str(python),
            "-m",
            "pip",
            "install",
            "--no-deps",
            "--no-index",
            "-q",
            "--disable-pip-version-check",
            str(wheel),
        ],
        check=True,
    )
    return env_dir


def _clean_env(tmp: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV", "RFWM_MODELS"))}
    env["RFWM_CACHE_DIR"] = str(tmp / "cache")
    return env


def test_wheel_holds_only_the_rfwm_namespace_and_the_shipped_models(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert top == {"rfwm", f"{wheel.name.split('-')[0]}-{wheel.name.split('-')[1]}.dist-info"}, top
    for model in (
        "rfwm/models/cjepa_e1.pt",
        "rfwm/models/wjepa_csi.pt",
        "rfwm/models/detector_e1.json",
        "rfwm/cli/main.py",
        "rfwm/sim_bridge/robot/env.py",
    ):
        assert model in names


def test_installed_rfwm_runs_the_closed_loop_outside_the_checkout(fresh_env, tmp_path):
    env = _clean_env(tmp_path)
    rfwm = str(fresh_env / "bin" / "rfwm")
    python = str(fresh_env / "bin" / "python")
    where = subprocess.check_output(
        [python, "-c", "import rfwm, rfwm.cli.main; print(rfwm.__file__)"], text=True, cwd=tmp_path, env=env
    ).strip()
    assert Path(where).is_relative_to(fresh_env), where
    for other in ("cli", "sim_bridge", "models"):
        probe = subprocess.run([python, "-c", f"import {other}"], cwd=tmp_path, env=env, capture_output=True)
        assert probe.returncode != 0, f"the wheel installed a top-level package {other!r}"
    helptext = subprocess.check_output([rfwm, "closed-loop", "--help"], text=True, cwd=tmp_path, env=env)
    assert str(ROOT) not in helptext and str(fresh_env) not in helptext
    out = tmp_path / "run"
    res = subprocess.run(
        [
            rfwm,
            "closed-loop",
            "--scenario",
            "E1",
            "--controller",
            "proposed",
            "--max-steps",
            "15",
            "--spacing",
            "0.5",
            "--no-overlap",
            "-o",
            str(out),
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 15
    models = json.loads((out / "config.json").read_text())["models"]
    for key in ("cjepa", "wjepa"):
        assert Path(models[key]).is_relative_to(fresh_env), models
