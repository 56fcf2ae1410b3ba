"""numba's compiled-code cache is keyed by the package sources (stale cross-file kernels)."""

import os
import time
from pathlib import Path

import numba.core.config as nb_config
import pytest

from rfwm.infra import numba_cache as NC


def _tree(root: Path, text: str) -> None:
    for pkg in NC._PACKAGES:
        (root / pkg / "sub").mkdir(parents=True, exist_ok=True)
        (root / pkg / "__init__.py").write_text("")
        (root / pkg / "sub" / "kernels.py").write_text(text)


def test_digest_follows_every_source_file(tmp_path):
    _tree(tmp_path, "x = 1\n")
    a = NC.source_digest(tmp_path)
    assert a == NC.source_digest(tmp_path) and len(a) == 16
    (tmp_path / "sim_bridge" / "sub" / "kernels.py").write_text("x = 2\n")  # a callee in another file
    b = NC.source_digest(tmp_path)
    assert b != a
    (tmp_path / "rfwm" / "sub" / "notes.txt").write_text("not python")
    assert NC.source_digest(tmp_path) == b


@pytest.fixture
def clean_numba_env(monkeypatch, tmp_path):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("RFWM_NUMBA_CACHE_DIR", str(tmp_path / "nb"))
    saved = nb_config.CACHE_DIR
    yield tmp_path / "nb"
    nb_config.CACHE_DIR = saved


def test_configure_points_numba_at_the_source_keyed_directory(clean_numba_env):
    base = clean_numba_env
    got = NC.configure()
    expected = base / NC.source_digest(Path(NC.__file__).resolve().parents[2])
    assert got == str(expected) and expected.is_dir()
    assert os.environ["NUMBA_CACHE_DIR"] == got and nb_config.CACHE_DIR == got


def test_a_users_numba_cache_dir_wins(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert NC.configure() is None
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")


def test_old_directories_are_pruned_but_recent_ones_kept(clean_numba_env):
    base = clean_numba_env
    base.mkdir(parents=True)
    old = time.time() - 3 * NC.MIN_AGE_S
    for i in range(6):  # six stale digests, two days old
        d = base / f"old{i}"
        d.mkdir()
        os.utime(d, (old + i, old + i))
    recent = base / "recent"
    recent.mkdir()  # used just now by another checkout
    current = Path(NC.configure())
    # the KEEP newest survive (the current one included); older ones go once a day unused
    assert {d.name for d in base.iterdir()} == {current.name, "recent", "old5", "old4"}


def test_an_unusable_cache_root_keeps_numbas_default(clean_numba_env, tmp_path, monkeypatch):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("RFWM_NUMBA_CACHE_DIR", str(blocker / "nb"))  # mkdir under a file fails
    assert NC.configure() is None
    assert "NUMBA_CACHE_DIR" not in os.environ
