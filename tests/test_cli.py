import json
import zipfile

import numpy as np
import pytest
from click.testing import CliRunner

import rfwm
from rfwm.cli.main import main


@pytest.fixture(scope="module")
def csi_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("csi")
    res = CliRunner().invoke(main, ["example-csi", "-o", str(d / "csi.npz"), "--steps", "200", "--seed", "3"])
    assert res.exit_code == 0, res.output
    return d / "csi.npz"


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_help_has_examples():
    for cmd in (
        [],
        ["spectrogram"],
        ["persistence-image"],
        ["example-csi"],
        ["train-cjepa"],
        ["eval-cjepa"],
        ["latents"],
        ["train-dqn"],
        ["eval-dqn"],
    ):
        res = run(*cmd, "--help")
        assert res.exit_code == 0 and "Example" in res.output


def test_example_csi(csi_file):
    with np.load(csi_file, allow_pickle=False) as z:
        assert z["csi"].shape == (200, 3, 8, 16) and z["csi"].dtype == np.complex64
    assert json.loads(csi_file.with_suffix(".json").read_text())["params"]["seed"] == 3


def test_spectrogram_round_trip(csi_file, tmp_path):
    out = tmp_path / "spec.npy"
    res = run(
        "spectrogram",
        csi_file,
        "-o",
        out,
        "--window-length",
        64,
        "--segment-length",
        32,
        "--stride",
        10,
        "--reduce",
        "none",
        "--plot",
        tmp_path / "spec.png",
    )
    assert res.exit_code == 0, res.output
    spec = np.load(out)
    csi = np.load(csi_file)["csi"]
    n_win = (200 - 64) // 10 + 1
    assert spec.shape == (n_win, 3, 8, 16, 32, 3)
    ref = rfwm.spectrogram(np.moveaxis(csi[20:84], 0, -1), 32)
    np.testing.assert_array_equal(spec[2], ref)
    meta = json.loads((tmp_path / "spec.json").read_text())
    assert meta["params"]["hop"] == 16 and meta["results"]["n_windows"] == n_win
    assert meta["results"]["first_call_seconds"] >= 0 and meta["results"]["ms_per_window"] > 0
    assert "ms/window after a first call of" in res.output
    assert (tmp_path / "spec.png").read_bytes()[:4] == b"\x89PNG"
    res = run(
        "spectrogram",
        csi_file,
        "-o",
        tmp_path / "ap.npy",
        "--window-length",
        64,
        "--segment-length",
        32,
        "--reduce",
        "ap",
        "--stride",
        50,
    )
    assert res.exit_code == 0 and np.load(tmp_path / "ap.npy").shape == (3, 3, 32, 3)
    res = run("spectrogram", csi_file, "-o", tmp_path / "one.npy", "--window-length", 200, "--segment-length", 32)
    assert res.exit_code == 0, res.output  # a single window
    one = json.loads((tmp_path / "one.json").read_text())["results"]
    assert one["n_windows"] == 1 and one["ms_per_window"] > 0
    ref_all = rfwm.spectrogram(np.moveaxis(csi, 0, -1), 32)
    np.testing.assert_array_equal(
        np.load(tmp_path / "one.npy")[0], ref_all.reshape((-1,) + ref_all.shape[-2:]).mean(axis=0)
    )
    # the defaults (stride 1, every channel averaged): each window as its own call, to the bit
    res = run("spectrogram", csi_file, "-o", tmp_path / "all.npy", "--window-length", 64, "--segment-length", 32)
    assert res.exit_code == 0, res.output
    every = np.load(tmp_path / "all.npy")
    assert every.shape == (200 - 64 + 1, 32, 3)
    for w in (0, 1, 17, 136):
        s = rfwm.spectrogram(np.moveaxis(csi[w : w + 64], 0, -1), 32)
        np.testing.assert_array_equal(every[w], s.reshape((-1,) + s.shape[-2:]).mean(axis=0))
    ref0 = rfwm.spectrogram(np.moveaxis(csi[0:64], 0, -1), 32)
    np.testing.assert_allclose(np.load(tmp_path / "ap.npy")[0], ref0.reshape(3, -1, 32, 3).mean(axis=1), rtol=1e-5)


def test_persistence_image_round_trip(csi_file, tmp_path):
    out = tmp_path / "pi.npy"
    res = run(
        "persistence-image",
        csi_file,
        "-o",
        out,
        "--window-length",
        64,
        "--dim",
        5,
        "--stride",
        20,
        "--homology",
        "0,1",
        "--pixels",
        12,
        "--plot",
        tmp_path / "pi.png",
    )
    assert res.exit_code == 0, res.output
    pi = np.load(out)
    assert pi.shape == ((200 - 64) // 20 + 1, 2, 12, 12) and np.all(np.isfinite(pi)) and pi.sum() > 0
    meta = json.loads((tmp_path / "pi.json").read_text())
    p = meta["params"]
    assert meta["results"]["first_call_seconds"] >= 0 and meta["results"]["ms_per_window"] > 0
    assert "ms/window after a first call of" in res.output
    csi = np.load(csi_file)["csi"].astype(np.complex128)
    gain = 10 * np.log10((np.abs(csi) ** 2).reshape(200, -1).mean(axis=1))
    dg = rfwm.persistence_diagrams(rfwm.delay_embedding(gain[40:104], 5))
    ref = rfwm.persistence_image(dg[1], p["birth_range"], p["pers_range"], p["pixel_size"], sigma=p["sigma"])
    np.testing.assert_allclose(pi[2, 1], ref, rtol=1e-12, atol=1e-15)
    res = run(
        "persistence-image",
        csi_file,
        "-o",
        tmp_path / "ap.npy",
        "--window-length",
        64,
        "--dim",
        5,
        "--stride",
        50,
        "--series",
        "gain-db-ap",
    )
    assert res.exit_code == 0 and np.load(tmp_path / "ap.npy").shape == (3, 3, 1, 20, 20)


def _bad_inputs(tmp):
    good = np.ones((100, 4), dtype=np.complex64)
    cases = {}
    cases["missing"] = (tmp / "nope.npy", "no such file")
    (tmp / "text.npy").write_text("hello world")
    cases["not_npy"] = (tmp / "text.npy", "not a .npy or .npz")
    np.save(tmp / "obj.npy", np.array([{"a": 1}, None], dtype=object), allow_pickle=True)
    cases["pickled"] = (tmp / "obj.npy", "pickled")
    np.save(tmp / "str.npy", np.array(["a", "b"]))
    cases["non_numeric"] = (tmp / "str.npy", "numeric")
    np.save(tmp / "empty.npy", np.zeros((0, 4)))
    cases["empty"] = (tmp / "empty.npy", "empty")
    nan = good.copy()
    nan[7, 2] = np.nan
    np.save(tmp / "nan.npy", nan)
    cases["nan"] = (tmp / "nan.npy", "NaN/Inf")
    inf = good.real.copy()
    inf[3, 0] = np.inf
    np.save(tmp / "inf.npy", inf)
    cases["inf"] = (tmp / "inf.npy", "NaN/Inf")
    np.save(tmp / "huge.npy", good.astype(np.complex128) * 1e200)
    cases["huge"] = (tmp / "huge.npy", "expected CSI magnitudes <= 1e+150")
    np.save(tmp / "short.npy", good[:20])
    cases["too_short"] = (tmp / "short.npy", "fewer than one window")
    raw = tmp / "good.npy"
    np.save(raw, good)
    (tmp / "trunc.npy").write_bytes(raw.read_bytes()[:150])
    cases["corrupt"] = (tmp / "trunc.npy", "corrupt")
    with zipfile.ZipFile(tmp / "bad.npz", "w") as z:
        z.writestr("other.npy", b"garbage")
        z.writestr("more.npy", b"garbage")
    cases["npz_no_key"] = (tmp / "bad.npz", "expected an array named")
    np.save(tmp / "scalar.npy", np.float64(3.0))
    cases["scalar"] = (tmp / "scalar.npy", "scalar")
    return cases


@pytest.mark.parametrize("command", ["spectrogram", "persistence-image"])
def test_bad_input_files(command, tmp_path):
    for name, (path, message) in _bad_inputs(tmp_path).items():
        out = tmp_path / f"out_{name}.npy"
        res = run(command, path, "-o", out, "--window-length", 64)
        assert res.exit_code == 2, (name, res.output)
        err = res.output.strip().splitlines()
        assert err[-1].startswith("error: ") and message in err[-1] and "Traceback" not in res.output, (
            name,
            res.output,
        )
        assert not out.exists(), name
        assert not list(tmp_path.glob(".out_*")), "temporary file left behind"


@pytest.mark.parametrize(
    "args, message",
    [
        (["spectrogram", "--window-length", 32, "--segment-length", 64], "must not exceed"),
        (["spectrogram", "--hop", 0], "hop must be in"),
        (["spectrogram", "--stride", 0], "must be >= 1"),
        (["persistence-image", "--dim", 0], "must be >= 1"),
        (["persistence-image", "--homology", "2"], "0 or 1"),
        (["persistence-image", "--homology", "x"], "comma-separated"),
        (["persistence-image", "--window-length", 8, "--dim", 10], "too short"),
        (["persistence-image", "--sigma", -1], "sigma"),
        (["persistence-image", "--series", "raw"], "raw needs a real"),
    ],
)
def test_bad_parameters(args, message, csi_file, tmp_path):
    out = tmp_path / "o.npy"
    res = run(args[0], csi_file, "-o", out, *args[1:])
    assert res.exit_code == 2 and message in res.output and "Traceback" not in res.output, res.output
    assert not out.exists()


def test_train_cjepa_without_episodes_is_refused_before_building_anything(tmp_path):
    out = tmp_path / "m.pt"
    res = run("train-cjepa", "--prefill", 0, "-o", out)
    assert res.exit_code == 2 and "--prefill: need >= 1 episode" in res.output, res.output
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    "args, option",
    [
        (("collect", "--max-steps", 10**12), "--max-steps"),
        (("drive", "--max-steps", 10**12), "--max-steps"),
        (("closed-loop", "--max-steps", 10**15), "--max-steps"),
        (("eval-cjepa", "--max-steps", 10**12), "--max-steps"),
        (("train-cjepa", "--batch", 10**6, "--seq", 10**6), "--batch/--seq"),
        (("train-dqn", "--data", "{data}", "--max-steps", 10**12), "--max-steps"),
        (("train-vit", "--data", "{data}", "--batch", 10**12), "--batch"),
        (("train-vae", "--data", "{data}", "--frames", 10**13), "--frames"),
    ],
)
def test_sizes_that_cannot_fit_in_memory_are_refused_before_any_work(args, option, tmp_path):
    """A size whose floor of memory (rfwm.experiments.memory_floors) exceeds what is available
    is refused up front, naming the option and both figures, and nothing is written."""
    data = tmp_path / "data"
    data.mkdir()
    out = tmp_path / "out"
    suffix = {"train-cjepa": ".pt", "train-dqn": ".pt", "train-vit": ".pt", "train-vae": ".pt", "drive": ".npz"}
    out = out.with_suffix(suffix.get(args[0], ""))
    res = run(*[str(a).format(data=data) for a in args], "-o", out)
    assert res.exit_code == 2, res.output
    assert f"error: {option}: expected sizes whose" in res.output and "GiB available, got" in res.output, res.output
    assert len(res.output.strip().splitlines()) == 1 and not out.exists()
    assert sorted(q.name for q in tmp_path.iterdir()) == ["data"]


def test_output_suffix_checked(csi_file, tmp_path):
    res = run("spectrogram", csi_file, "-o", tmp_path / "spec.txt")
    assert res.exit_code == 2 and "must end in .npy" in res.output


def test_spec_defaults_are_the_library_defaults():
    """A default restated by a spec is read from the library function or config it feeds."""
    from rfwm.experiments.data import CollectSpec, DriveSpec
    from rfwm.experiments.radio import AtlasSpec, ChannelSpec
    from rfwm.experiments.representations import ExampleCSISpec, PersistenceImageSpec, SpectrogramSpec
    from rfwm.sim_bridge.radio.atlas import GridConfig
    from rfwm.sim_bridge.radio.config import SolverConfig
    from rfwm.sim_bridge.robot.env import RoadLoopEnv
    from rfwm.sim_bridge.robot.rollout import Policy
    from rfwm.synthetic import example_csi

    def default(fn, name):
        import inspect

        return inspect.signature(fn).parameters[name].default

    for spec in (CollectSpec(), DriveSpec(), AtlasSpec(), ChannelSpec()):
        assert spec.spacing == GridConfig.spacing
    for spec in (AtlasSpec(), ChannelSpec()):
        assert spec.max_depth == SolverConfig.max_depth and spec.diffraction == SolverConfig.diffraction
    d = DriveSpec()
    assert (d.max_steps, d.laps) == (default(RoadLoopEnv, "max_steps"), default(RoadLoopEnv, "laps"))
    assert CollectSpec().epsilon == default(Policy, "epsilon")
    e = ExampleCSISpec()
    assert (e.steps, e.speed) == (default(example_csi, "n_steps"), default(example_csi, "speed"))
    s = SpectrogramSpec()
    assert (s.hop, s.stride, s.window) == tuple(
        default(rfwm.sliding_spectrograms, k) for k in ("hop", "stride", "window")
    )
    p = PersistenceImageSpec()
    assert (p.delay, p.stride) == (default(rfwm.windowed_diagrams, "delay"), default(rfwm.windowed_diagrams, "stride"))
    assert p.homology == default(rfwm.persistence_images, "homology")


def test_options_take_their_defaults_from_the_specs():
    import click

    names = ["example-csi", "spectrogram", "persistence-image", "scene", "channel", "collect", "drive"]
    cmds = [main.commands[n] for n in names] + list(main.commands["atlas"].commands.values())
    for cmd in cmds:
        for p in cmd.params:
            if getattr(p, "spec_field", None):
                spec_cls, name = p.spec_field
                d = spec_cls.field_default(name)
                assert p.default == (",".join(map(str, d)) if isinstance(d, tuple) else d), (cmd.name, p.name)
            elif isinstance(p, click.Option) and not p.is_flag and not p.required:
                assert p.default in (None, getattr(click.core, "UNSET", None)), (cmd.name, p.name, p.default)


def test_run_functions_write_what_the_commands_write(csi_file, tmp_path):
    from rfwm.experiments.representations import (
        ExampleCSISpec,
        PersistenceImageSpec,
        SpectrogramSpec,
        example_csi_file,
        persistence_image_file,
        spectrogram_file,
    )

    r = example_csi_file(ExampleCSISpec(steps=200, seed=3), tmp_path / "csi.npz")
    assert r == {"shape": [200, 3, 8, 16]}
    with np.load(csi_file) as a, np.load(tmp_path / "csi.npz") as b:
        assert set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)
    spec = SpectrogramSpec(window_length=64, segment_length=32, stride=10, reduce="ap")
    done = []
    r = spectrogram_file(spec, csi_file, tmp_path / "spec.npy", progress=done.append, on_windows=done.append)
    res = run(
        "spectrogram",
        csi_file,
        "-o",
        tmp_path / "cli.npy",
        "--window-length",
        64,
        "--segment-length",
        32,
        "--stride",
        10,
        "--reduce",
        "ap",
    )
    assert res.exit_code == 0, res.output
    np.testing.assert_array_equal(np.load(tmp_path / "spec.npy"), np.load(tmp_path / "cli.npy"))
    assert r["n_windows"] == done[0] == sum(done[1:]) == 14 and r["shape"] == [14, 3, 32, 3]
    spec = PersistenceImageSpec(window_length=64, dim=5, stride=20, homology=(0, 1), pixels=12)
    r = persistence_image_file(spec, csi_file, tmp_path / "pi.npy")
    res = run(
        "persistence-image",
        csi_file,
        "-o",
        tmp_path / "pi_cli.npy",
        "--window-length",
        64,
        "--dim",
        5,
        "--stride",
        20,
        "--homology",
        "0,1",
        "--pixels",
        12,
    )
    assert res.exit_code == 0, res.output
    np.testing.assert_array_equal(np.load(tmp_path / "pi.npy"), np.load(tmp_path / "pi_cli.npy"))
    side = json.loads((tmp_path / "pi.json").read_text())
    assert side["params"]["homology"] == [0, 1] and side["results"]["n_windows"] == r["n_windows"] == 7
    with pytest.raises(rfwm.InputError, match="--segment-length 80 must not exceed --window-length 64"):
        SpectrogramSpec(window_length=64, segment_length=80).validate()
    with pytest.raises(rfwm.InputError, match="--sigma must be > 0"):
        PersistenceImageSpec(sigma=0.0).validate()


def test_atlas_bar_follows_a_growing_total_in_one_bar():
    """An atlas's node count grows while its path-set boundaries are bisected: the bar keeps
    one line, takes the new total and closes only when told."""
    from rfwm.cli.common import atlas_bar

    bar = atlas_bar("ray tracing E1 atlas")
    bar.to(0, 100)
    first = bar.bar
    for done in range(10, 101, 10):
        bar.to(done, 100)
    for done in range(110, 200, 10):
        bar.to(done, done)
    assert bar.bar is first and (bar.bar.n, bar.bar.total) == (190, 190)
    bar.close()
    assert bar.bar is None
