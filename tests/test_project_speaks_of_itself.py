"""The project speaks of itself only: no development diary in the tracked tree.

Code, comments, docstrings, documentation, test names and printed output say what the code
does and why. References to work sessions, issue numbers or the previous sitting belong in
the version history, not in the files. This test greps every tracked text file (``git
ls-files``; the binary shipped models under ``models/`` are skipped, and so is this file,
which has to spell the patterns out) and lists each offending line as ``path:line: text``.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

DIARY = re.compile(
    r"\bsessions?\s+\d+|\bthis\s+session\b|\bissue\s+#?\d+|\bin\s+session\b|\blast\s+session\b", re.IGNORECASE
)
BINARY_SUFFIXES = {".pt", ".png", ".gif", ".npz", ".npy", ".pkl", ".so", ".bin"}


def tracked_text_files() -> list[Path]:
    """Tracked files as ``git ls-files`` lists them, without the binary model files."""
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    files = []
    for name in out.decode("utf-8").split("\0"):
        if not name:
            continue
        path = Path(name)
        if path.suffix in BINARY_SUFFIXES or (path.parts[0] == "models" and path.suffix not in {".json", ".py", ".md"}):
            continue
        files.append(ROOT / path)
    return files


def diary_lines(files: list[Path]) -> list[str]:
    """``path:line: text`` for every line of ``files`` that matches :data:`DIARY`."""
    hits = []
    for path in files:
        try:
            text = path.read_text(encoding="utf-8")
        except (UnicodeDecodeError, FileNotFoundError):
            continue
        for number, line in enumerate(text.splitlines(), 1):
            if DIARY.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:160]}")
    return hits


def test_the_pattern_finds_diary_language():
    s, i = "sess" + "ion", "iss" + "ue"  # spelled apart so this file passes its own grep
    for line in (
        f"measured in {s} 12",
        f"{s.capitalize()}s 8-11 ran elsewhere",
        f"see {i} #1172",
        f"{i.capitalize()} 2 is open",
        f"this {s}'s figures",
        f"as in {s}",
        f"the last {s}",
    ):
        assert DIARY.search(line), line
    for line in ("a sessionless setup", "the issue's reading", "tissue 3", "session-keyed cache"):
        assert not DIARY.search(line), line


@pytest.mark.skipif(shutil.which("git") is None or not (ROOT / ".git").exists(), reason="needs a git checkout")
def test_no_development_diary_in_the_tracked_tree():
    hits = diary_lines(tracked_text_files())
    assert not hits, "development-diary language in tracked files:\n" + "\n".join(hits)


def test_benchmark_results_file_is_rendered_from_its_json():
    """``benchmarks/RESULTS.md`` is generated (``python benchmarks/results.py``) from
    ``benchmarks/results/*.json``; the committed file says what the JSON says."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("bench_results", ROOT / "benchmarks" / "results.py")
    results = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = results  # dataclasses look their module up while the class is built
    try:
        spec.loader.exec_module(results)
    finally:
        del sys.modules[spec.name]
    rendered = results.render(ROOT / "benchmarks" / "results")
    assert rendered == (ROOT / "benchmarks" / "RESULTS.md").read_text(encoding="utf-8"), (
        "benchmarks/RESULTS.md is out of date: run `.venv/bin/python benchmarks/results.py`"
    )
