"""Start-up: PyBullet says nothing, `rfwm warmup` finds every kernel, and the start-up
figures are in the benchmark results."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner

from rfwm.cli.main import main

ROOT = Path(__file__).resolve().parents[1]


def test_pybullet_prints_no_banner():
    code = (
        "from rfwm.sim_bridge.robot.world import RobotWorld\n"
        "from rfwm.sim_bridge.scene import default_scene\n"
        "w = RobotWorld(default_scene()); w.render(); w.close(); print('done')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout == "done\n"
    assert "pybullet build time" not in r.stderr and "argv[0]" not in r.stderr


def test_quiet_c_output_discards_c_writes_and_restores_them():
    code = (
        "import ctypes, os\n"
        "from rfwm.infra.quiet import quiet_c_output\n"
        "libc = ctypes.CDLL(None)\n"
        "with quiet_c_output():\n"
        "    libc.printf(b'hidden\\n'); os.write(2, b'hidden too\\n')\n"
        "libc.printf(b'shown\\n'); libc.fflush(None)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout == "shown\n" and r.stderr == ""


def test_warmup_finds_the_kernels():
    import rfwm.representations.persistence_image  # noqa: F401
    import rfwm.representations.sliding_spectrogram  # noqa: F401
    import rfwm.sim_bridge.scene.road  # noqa: F401  (dispatchers() lists the loaded modules' kernels)
    from rfwm.infra.warmup import dispatchers

    names = dispatchers()
    assert len(names) >= 20
    assert "rfwm.sim_bridge.scene.road._project_kernel" in names
    assert "warmup" in main.commands
    assert "Compile and cache every numba kernel" in CliRunner().invoke(main, ["warmup", "--help"]).output


def test_startup_figures_are_recorded():
    doc = json.loads((ROOT / "benchmarks" / "results" / "startup.json").read_text())
    rows = {r[0]: r for b in doc["blocks"] if b["kind"] == "table" for r in b["rows"]}
    assert any("closed-loop" in case for case in rows) and any("spectrogram" in case for case in rows)


def test_a_command_imports_only_its_own_module():
    """`rfwm spectrogram` loads neither torch nor the simulators; `rfwm --help` still lists
    every command."""
    code = (
        "import sys\n"
        "from rfwm.cli.main import main\n"
        "main(['spectrogram', '--help'], standalone_mode=False)\n"
        "print(sorted(m for m in ('torch', 'pybullet', 'sionna', 'rfwm.experiments.closed_loop') if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"
    listing = CliRunner().invoke(main, ["--help"]).output
    for name in ("spectrogram", "closed-loop", "train-wjepa", "sweep", "example-csi", "atlas"):
        assert f"  {name} " in listing


def test_lazy_command_table():
    import click

    from rfwm.cli.lazy import LazyCommands

    table = LazyCommands({"report": "rfwm.cli.closed_loop:report_cmd"})
    assert "report" in table and "nope" not in table and list(table) == ["report"]
    assert isinstance(table["report"], click.Command) and table.get("nope") is None
    assert len(table) == 1 and table.keys() == ["report"]
