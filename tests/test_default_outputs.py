"""Commands run as written: without -o they write beside their input or into the working
directory, they never overwrite an output without --force, and only commands with
randomness take --seed."""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner

from rfwm.cli.main import main
from rfwm.experiments.outputs import channel_output, closed_loop_output, collect_output, representation_output

DETERMINISTIC = ("scene", "channel", "atlas build", "atlas info", "spectrogram", "persistence-image", "latents")
RANDOM = ("example-csi", "collect", "drive", "closed-loop", "train-cjepa", "train-wjepa", "train-dqn", "eval-wjepa")


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _command(name: str) -> click.Command:
    cmd = main
    for part in name.split():
        cmd = cmd.commands[part]
    return cmd


@pytest.fixture
def csi(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = _run("example-csi", "--steps", "200")  # no -o: csi.npz in the working directory
    assert r.exit_code == 0, r.output
    return tmp_path / "csi.npz"


def test_default_paths():
    assert representation_output(Path("data/csi.npz"), "spectrogram") == Path("data/csi.spectrogram.npy")
    assert closed_loop_output("E4", "pid", 3) == Path("runs/E4/pid_s3")
    assert closed_loop_output("E1", "pid", 0, Path("scenes/hall.toml")) == Path("runs/hall-E1/pid_s0")
    assert channel_output("E1") == Path("csi_e1.npz")
    assert collect_output("E2", "pid-eps") == Path("data/e2_pid-eps")


@pytest.mark.parametrize("command,kind", [("spectrogram", "spectrogram"), ("persistence-image", "persistence-image")])
def test_representation_beside_its_input(csi, command, kind):
    r = _run(command, "csi.npz", "--window-length", "64", "--stride", "8")
    assert r.exit_code == 0, r.output
    out = csi.parent / f"csi.{kind}.npy"
    assert r.output.count("\n") == 1 and r.output.startswith(f"wrote csi.{kind}.npy ")
    assert np.load(out).shape[0] == (200 - 64) // 8 + 1
    sidecar = json.loads(out.with_suffix(".json").read_text())
    assert sidecar["command"] == command and "seed" not in sidecar["params"]
    again = _run(command, "csi.npz", "--window-length", "64", "--stride", "8")
    assert again.exit_code == 2
    assert (
        again.output.strip()
        == f"error: csi.{kind}.npy: already exists; pass --force to overwrite it or choose another -o"
    )
    forced = _run(command, "csi.npz", "--window-length", "64", "--stride", "8", "--force")
    assert forced.exit_code == 0, forced.output


def test_existing_outputs_are_refused_before_any_work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "runs" / "E4" / "proposed_s0"
    run.mkdir(parents=True)
    (run / "metrics.json").write_text("{}")
    r = _run("closed-loop", "--scenario", "E4")
    assert r.exit_code == 2 and "runs/E4/proposed_s0: already exists; pass --force" in r.output
    (tmp_path / "wjepa_csi.pt").write_bytes(b"")
    r = _run("train-wjepa")
    assert r.exit_code == 2 and "wjepa_csi.pt: already exists" in r.output
    (tmp_path / "csi.npz").write_bytes(b"")
    assert _run("example-csi").exit_code == 2


def test_train_wjepa_takes_data_and_latents_together(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = _run("train-wjepa", "--data", tmp_path)
    assert r.exit_code == 2 and "give both --data and --latents, or neither" in r.output


def test_default_dataset_is_keyed_by_its_settings():
    from rfwm.experiments.default_data import dataset_dir, dataset_settings

    a, b = dataset_settings(16, 5), dataset_settings(8, 5)
    assert dataset_dir(a) != dataset_dir(b) and dataset_dir(a) == dataset_dir(dataset_settings(16, 5))
    assert dataset_dir(a).parent.name == "datasets"


@pytest.mark.parametrize("name", DETERMINISTIC)
def test_no_seed_where_nothing_is_random(name):
    assert "seed" not in {p.name for p in _command(name).params}


@pytest.mark.parametrize("name", RANDOM)
def test_seed_where_something_is_random(name):
    assert "seed" in {p.name for p in _command(name).params}


def _all_commands(group: click.Group = main):
    for cmd in group.commands.values():
        yield from _all_commands(cmd) if isinstance(cmd, click.Group) else (cmd,)


def test_no_command_requires_an_output_option():
    required = [c.name for c in _all_commands() for p in c.params if p.name == "output" and p.required]
    assert not required
