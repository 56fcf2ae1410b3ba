"""Capture formats: files written in each tool's published byte layout from a known array
read back (through csiread) as the same array as the .npy; time stamps, the non-uniform
sampling report and resampling; ``--format auto``; truncated and corrupt captures refused
with one line naming the file and byte offset (exit 2); ``rfwm csi-info``."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from rfwm.capture import FORMATS, detect_format, load_csi, synth
from rfwm.cli.main import main
from rfwm.infra.errors import InputError

T = 24
RNG = np.random.default_rng(7)


def ints(shape, limit):
    """Integer-valued complex64 CSI in [-limit, limit)."""
    return (RNG.integers(-limit, limit, shape) + 1j * RNG.integers(-limit, limit, shape)).astype(np.complex64)


def jittered(n=T, dt=0.01, drop=(9, 10)):
    """Time stamps every ``dt`` s with the samples at ``drop`` lost (a 3-interval gap)."""
    t = np.arange(n + len(drop)) * dt + 5.0
    return np.delete(t, drop)


# name -> (file name, writer(path, csi, t), csi shape, value limit)
CAPTURES = {
    "intel": ("walk.dat", lambda p, x, t: synth.write_intel(p, x, 3, 2, t), (T, 6, 30), 128),
    "atheros": ("ath.dat", lambda p, x, t: synth.write_atheros(p, x, 2, 2, t), (T, 4, 56), 512),
    "atheros-le": ("ath_le.dat", lambda p, x, t: synth.write_atheros(p, x, 3, 1, t, order="<"), (T, 3, 114), 512),
    "nexmon": ("pi.pcap", lambda p, x, t: synth.write_nexmon(p, x, [(0, 0), (0, 1), (1, 0)], t), (T, 3, 64), 30000),
    "esp32": ("esp.csv", lambda p, x, t: synth.write_esp32(p, x, t, preamble="I (42) boot: ready\n"), (T, 1, 64), 128),
    "picoscenes": ("rx.csi", lambda p, x, t: synth.write_picoscenes(p, x, 3, t), (T, 3, 56), 512),
}


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    """{name: (capture path, .npy of the same CSI, time stamps)}."""
    d = tmp_path_factory.mktemp("captures")
    out = {}
    for name, (fname, write, shape, limit) in CAPTURES.items():
        x, t = ints(shape, limit), jittered()
        write(d / fname, x, t)
        np.save(d / f"{name}.npy", x)
        out[name] = (d / fname, d / f"{name}.npy", t)
    return out


@pytest.mark.parametrize("name", list(CAPTURES))
def test_each_capture_format_reads_back_the_array_of_the_npy(captures, name):
    path, npy, t = captures[name]
    cap = load_csi(path)
    assert cap.format == name.split("-")[0] == detect_format(path)
    assert cap.csi.dtype == np.complex64
    np.testing.assert_array_equal(cap.csi, load_csi(npy).csi)
    np.testing.assert_allclose(cap.timestamps_s, t, atol=1e-6)
    assert len(cap.antennas) == cap.csi.shape[1]


@pytest.mark.parametrize("chip", ["nexmon-4358", "nexmon-4366c0"])
def test_packed_float_chips_read_back_on_one_scale(tmp_path, chip):
    """Each step's values share a power of two (2**-6 .. 2**6) that differs between steps:
    csiread's per-packet autoscale is undone, so every packet reads back as written."""
    from rfwm.capture.nexmon import FLOAT_LAYOUTS

    scale = np.exp2(RNG.integers(-6, 7, T)).astype(np.float32)
    x = (ints((T, 2, 64), 128) * scale[:, None, None]).astype(np.complex64)
    x[3, 1, :5] = 0  # zero subcarriers carry no exponent
    t = jittered()
    path = tmp_path / "bcm.pcap"
    synth.write_nexmon(path, x, [(0, 0), (1, 0)], t, float_layout=FLOAT_LAYOUTS[chip])
    cap = load_csi(path, format=chip)
    assert cap.format == chip and cap.csi.dtype == np.complex64
    np.testing.assert_array_equal(cap.csi, x)
    np.testing.assert_allclose(cap.timestamps_s, t, atol=1e-6)


def test_packed_float_words_against_their_layout():
    """One hand-built word per chip: sign bits above each mantissa, exponent at the bottom."""
    words = synth.pack_nexmon_floats(np.array([-3 + 5j, 0.5 - 0.25j]), 9, 5)
    # -3 + 5j with 8-bit mantissas: e = 3 - 8 = -5, m_re = 96, m_im = 160
    assert int(words[0]) == (1 << 22) | (96 << 14) | (160 << 5) | (-5 & 0x1F)
    # 0.5 - 0.25j: e = 0 - 8 = -8, m_re = 128, m_im = 64, imaginary sign set
    assert int(words[1]) == (128 << 14) | (1 << 13) | (64 << 5) | (-8 & 0x1F)
    with pytest.raises(ValueError, match="significant bits"):
        synth.pack_nexmon_floats(np.array([-161 - 256j]), 9, 5)  # 9 bits under one exponent


def test_layout_labels_and_subcarriers(captures):
    intel = load_csi(captures["intel"][0])
    assert intel.antennas[:3] == ("rx0-tx0", "rx0-tx1", "rx1-tx0")
    assert intel.subcarriers[0] == -28 and intel.subcarriers[-1] == 28 and len(intel.subcarriers) == 30
    nex = load_csi(captures["nexmon"][0])
    assert nex.antennas == ("core0-ss0", "core0-ss1", "core1-ss0")  # ordered by core, then stream
    pico = load_csi(captures["picoscenes"][0])
    assert pico.info["device"] == "QCA9300" and list(pico.subcarriers[:2]) == [-28, -27]


def test_array_files_read_back_with_key_and_time_stamps(tmp_path):
    import h5py
    import scipy.io

    x, t = ints((T, 3, 16), 1000), jittered()
    scipy.io.savemat(tmp_path / "v5.mat", {"trace": x, "t": t})
    synth.write_mat73(tmp_path / "v73.mat", {"trace": x, "timestamps": t})
    with h5py.File(tmp_path / "cap.h5", "w") as f:
        f["trace"], f["timestamps"] = x, t
    np.savez(tmp_path / "cap.npz", trace=x, timestamps=t)
    for name, fmt in (("v5.mat", "mat"), ("v73.mat", "mat73"), ("cap.h5", "hdf5"), ("cap.npz", "npz")):
        cap = load_csi(tmp_path / name, key="trace")
        assert cap.format == fmt == detect_format(tmp_path / name), name
        np.testing.assert_array_equal(cap.csi, x)
        np.testing.assert_allclose(cap.timestamps_s, t)
    with pytest.raises(InputError, match="no variable named 'other'"):
        load_csi(tmp_path / "v5.mat", key="other")


def test_non_uniform_sampling_is_reported_and_resampled(captures):
    cap = load_csi(captures["intel"][0])
    s = cap.sampling()
    assert not s.uniform and s.gaps == 1 and s.rate_hz == pytest.approx(100.0)
    assert "non-uniform" in s.describe()
    r = load_csi(captures["intel"][0], resample=True)
    assert r.sampling().uniform and r.csi.shape == (T + 2, 6, 30)
    np.testing.assert_allclose(np.diff(r.timestamps_s), 0.01, atol=1e-9)
    np.testing.assert_allclose(r.csi[:9], cap.csi[:9], atol=1e-4)  # samples before the gap lie on the grid
    gap = (cap.csi[8] * 2 + cap.csi[9]) / 3  # the first missing sample: a third of the way across
    np.testing.assert_allclose(r.csi[9], gap, rtol=1e-5, atol=1e-4)


def test_auto_detects_by_content_when_the_extension_says_nothing(captures, tmp_path):
    for name in ("intel", "atheros", "nexmon", "picoscenes", "esp32"):
        renamed = tmp_path / f"{name}.bin"
        renamed.write_bytes(captures[name][0].read_bytes())
        assert detect_format(renamed) == name
    (tmp_path / "noise.bin").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(InputError, match="cannot tell the capture format.*--format"):
        detect_format(tmp_path / "noise.bin")
    assert set(FORMATS) >= {"intel", "atheros", "nexmon", "esp32", "picoscenes", "mat", "mat73", "hdf5"}


def _cut(path, size, tmp_path):
    out = tmp_path / f"cut_{size}{path.suffix}"
    out.write_bytes(path.read_bytes()[:size])
    return out


@pytest.mark.parametrize("name", list(CAPTURES))
def test_truncated_capture_exits_2_naming_file_and_offset(captures, tmp_path, name):
    path = captures[name][0]
    cut = _cut(path, len(path.read_bytes()) - 7, tmp_path)
    res = CliRunner().invoke(main, ["csi-info", str(cut)])
    assert res.exit_code == 2, res.output
    line = res.output.strip()
    assert "\n" not in line and str(cut) in line and "truncated at byte" in line


def test_corrupt_records_name_their_offset(captures, tmp_path):
    data = bytearray(captures["intel"][0].read_bytes())
    second = 2 + int.from_bytes(data[:2], "big")
    data[second + 3 + 8] = 7  # Nrx of the second record
    (tmp_path / "bad.dat").write_bytes(bytes(data))
    with pytest.raises(InputError, match=f"corrupt at byte {second}: bfee record with Nrx=7"):
        load_csi(tmp_path / "bad.dat")
    data = bytearray(captures["picoscenes"][0].read_bytes())
    data[4:8] = b"\0\0\0\0"  # the first frame's magic
    (tmp_path / "bad.csi").write_bytes(bytes(data))
    with pytest.raises(InputError, match="corrupt at byte 4: frame magic"):
        load_csi(tmp_path / "bad.csi", format="picoscenes")
    x = np.zeros((T, 4), np.complex64)
    import scipy.io

    scipy.io.savemat(tmp_path / "v5.mat", {"csi": x})
    synth.write_mat73(tmp_path / "v73.mat", {"csi": x})
    for name in ("v5.mat", "v73.mat"):
        cut = _cut(tmp_path / name, (tmp_path / name).stat().st_size - 20, tmp_path)
        with pytest.raises(InputError, match=f"{cut}: truncated at byte \\d+: (MAT data element|its HDF5 superblock)"):
            load_csi(cut)
    np.save(tmp_path / "x.npy", x)
    cut = _cut(tmp_path / "x.npy", 200, tmp_path)
    with pytest.raises(InputError, match="truncated at byte 200"):
        load_csi(cut)


def test_csi_info_prints_layout_and_sampling(captures):
    res = CliRunner().invoke(main, ["csi-info", str(captures["nexmon"][0])])
    assert res.exit_code == 0, res.output
    assert "(24, 3, 64) complex64" in res.output and "core0-ss1" in res.output and "non-uniform" in res.output
    res = CliRunner().invoke(main, ["csi-info", str(captures["esp32"][0]), "--resample", "--json"])
    info = json.loads(res.output)
    assert info["format"] == "esp32" and info["shape"] == [T + 2, 1, 64] and info["uniform"]
    res = CliRunner().invoke(main, ["csi-info", str(captures["intel"][0]), "--key", "csi"])
    assert res.exit_code == 2 and "--key names a variable" in res.output


def test_representation_commands_take_format_and_key(captures, tmp_path):
    path = str(captures["intel"][0])
    res = CliRunner().invoke(main, ["spectrogram", path, "-o", str(tmp_path / "s.npy"), "--format", "esp32"])
    assert res.exit_code == 2 and "no CSI_DATA lines" in res.output
    res = CliRunner().invoke(main, ["persistence-image", path, "-o", str(tmp_path / "p.npy"), "--window-length", "99"])
    assert res.exit_code == 2 and f"{T} samples on axis 0" in res.output  # read as (T, 6, 30) before any window
    res = CliRunner().invoke(main, ["spectrogram", path, "-o", str(tmp_path / "s.npy"), "--format", "dat"])
    assert res.exit_code == 2 and "'dat' is not one of" in res.output


@pytest.mark.slow  # compiles the spectrogram kernels on a cold cache
def test_spectrogram_reads_a_capture_with_format_and_resample(captures, tmp_path):
    path = captures["atheros"][0]
    out = tmp_path / "spec.npy"
    args = ["spectrogram", str(path), "-o", str(out), "--window-length", "16", "--segment-length", "8"]
    res = CliRunner().invoke(main, args + ["--format", "atheros"])
    assert res.exit_code == 0, res.output
    assert "non-uniform" in res.output and np.load(out).shape[0] == T - 16 + 1
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["params"]["input_format"] == "atheros" and side["results"]["uniform_sampling"] is False
    res = CliRunner().invoke(main, args + ["--resample", "--force"])
    assert res.exit_code == 0, res.output
    assert np.load(out).shape[0] == T + 2 - 16 + 1 and "note:" not in res.output
