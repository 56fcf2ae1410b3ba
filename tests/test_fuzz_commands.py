"""Every command, given bad options, bad files or an unwritable output, exits with status 2 and one
``error:`` line, shows no traceback and leaves nothing at its output paths.

The cases are generated (hypothesis): an out-of-range or non-finite number for an option bound
to a spec field with bounds, a value outside an option's choices, text for a number, an output
whose parent is a file or that is a folder, and a broken input file (empty, text, truncated,
pickled, NaN, wrong shape) where a command reads one. Every case is refused before the work
starts, so each runs in-process in milliseconds.
"""

from __future__ import annotations

import math
import pickle
import re
import shutil
from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rfwm.cli.main import main
from rfwm.experiments.spec import SEED_MAX


def _commands(group: click.Group = main, prefix: tuple = ()) -> dict[tuple, click.Command]:
    out = {}
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            out |= _commands(cmd, prefix + (name,))
        else:
            out[prefix + (name,)] = cmd
    return out


COMMANDS = _commands()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Inputs every command accepts (a CSI file, an episode folder, a grid, a run folder) and
    broken files of each kind."""
    d = tmp_path_factory.mktemp("fuzz_inputs")
    res = CliRunner().invoke(main, ["example-csi", "-o", str(d / "csi.npz"), "--steps", "200"])
    assert res.exit_code == 0, res.output
    (d / "data").mkdir()
    (d / "runs").mkdir()
    (d / "grid.toml").write_text("[fixed]\nmax_steps = 5\n[axes]\nseed = [0]\n")
    (d / "afile").write_text("a file, not a folder\n")
    good = (d / "csi.npz").read_bytes()
    broken = {
        "empty": b"",
        "text": b"hello, not an array\n",
        "truncated": good[: len(good) // 2],
    }
    for name, data in broken.items():
        (d / f"{name}.npz").write_bytes(data)
    np.savez(d / "pickled.npz", csi=np.array([{"a": 1}], dtype=object))
    with np.load(d / "csi.npz") as z:
        csi = z["csi"].copy()
    csi.flat[7] = np.nan
    np.savez(d / "nan.npz", csi=csi)
    np.savez(d / "shape.npz", csi=np.zeros(3, np.complex64))
    (d / "pickle.pt").write_bytes(pickle.dumps({"format": "x"}))
    return d


def _required_args(path: tuple, inputs: Path) -> list[str]:
    """Arguments that make a command's required options and arguments valid."""
    cmd = COMMANDS[path]
    args: list[str] = []
    for p in cmd.params:
        if not p.required:
            continue
        if isinstance(p, click.Argument):
            value = {"csi": "csi.npz", "grid": "grid.toml", "runs": "runs"}.get(p.name, "csi.npz")
            args.append(str(inputs / value))
        elif p.name == "output":
            continue
        elif isinstance(p.type, click.Path):
            args += [p.opts[-1], str(inputs / "data")]
        elif isinstance(p.type, click.Choice):
            args += [p.opts[-1], str(p.type.choices[0])]
        else:
            args += [p.opts[-1], "8,16" if p.name == "values" else "1"]
    return args


def _output_param(path: tuple):
    return next((p for p in COMMANDS[path].params if p.name == "output"), None)


def _bad_numbers(path: tuple) -> list[tuple[str, str]]:
    """(flag, value) pairs every spec-bound number option must refuse."""
    out = []
    for p in COMMANDS[path].params:
        field = getattr(p, "spec_field", None)
        if field is None or not isinstance(p.type, (click.types.IntParamType, click.types.FloatParamType)):
            continue
        flag = p.opts[-1]
        meta = field[0]._field(field[1]).metadata
        lo, hi = meta.get("minimum"), meta.get("maximum")
        if field[1] in ("seed",) or field[1].endswith("_seed"):
            lo, hi = 0, SEED_MAX
        if isinstance(p.type, click.types.FloatParamType):
            out += [(flag, "nan"), (flag, "inf"), (flag, "-inf")]
        else:
            out.append((flag, "1.5e3x"))
        if lo is not None:
            out.append((flag, str(math.floor(lo) - 1 if isinstance(p.type, click.types.IntParamType) else lo - 1.0)))
        if hi is not None:
            out.append((flag, str(math.floor(hi) + 1 if isinstance(p.type, click.types.IntParamType) else hi + 1.0)))
    for p in COMMANDS[path].params:
        if isinstance(p.type, click.Choice) and p.opts[-1].startswith("--"):
            out.append((p.opts[-1], "no-such-choice"))
    return out


def _bad_options(path: tuple, inputs: Path) -> list[tuple[str, ...]]:
    """Arguments every command must refuse: an unknown option, a cache folder that is a file."""
    out = [("--no-such-option",)]
    if any(p.name == "cache_dir" for p in COMMANDS[path].params):
        out.append(("--cache-dir", str(inputs / "afile")))
    return out


CSI_READERS = [p for p in COMMANDS if any(a.name == "csi" for a in COMMANDS[p].params) and _output_param(p)]
BROKEN = ["empty", "text", "truncated", "pickled", "nan", "shape"]


def _cases():
    """Strategies of (command path, extra args, what): one per kind of bad input."""
    numbers = [(p, [f, v], f"{f}={v}") for p in COMMANDS for f, v in _bad_numbers(p)]
    options = [(p, i) for p in COMMANDS for i in range(len(_bad_options(p, Path("."))))]
    outputs = [(p, kind) for p in COMMANDS if _output_param(p) is not None for kind in ("parent-is-file", "is-folder")]
    return st.one_of(
        st.sampled_from(numbers).map(lambda c: ("number",) + c),
        st.sampled_from(outputs).map(lambda c: ("output", c[0], c[1], c[1])),
        st.tuples(st.sampled_from(CSI_READERS), st.sampled_from(BROKEN)).map(lambda c: ("file", c[0], c[1], c[1])),
        st.sampled_from(options).map(lambda c: ("option", c[0], c[1], c[1])),
    )


def _folder_output(path: tuple) -> bool:
    from rfwm.cli.errors import _is_folder

    return _is_folder(_output_param(path))


def _out_name(path: tuple) -> str:
    """``out`` for a folder output, else ``out`` with the suffix its help names."""
    param = _output_param(path)
    if param is None or _folder_output(path):
        return "out"
    suffix = re.search(r"\.(npz|npy|pt|json|toml)\b", param.help or "")
    return "out." + (suffix.group(1) if suffix else "npz")


def _prepare(kind: str, path: tuple, extra, inputs: Path, work: Path) -> list[str]:
    """The command line of a case (creating the folder or file an output case needs)."""
    args = _required_args(path, inputs)
    out = work / _out_name(path)
    if kind == "file":
        args[0] = str(inputs / f"{extra}.npz")
    if kind == "output":
        if extra == "parent-is-file":
            out = inputs / "afile" / out.name
        elif _folder_output(path):
            out = work / "out_file"
            out.write_text("a file where a folder should be\n")
        else:
            out.mkdir()
    if _output_param(path) is not None:
        args += ["-o", str(out)]
    if kind == "option":
        return [*path, *args, *_bad_options(path, inputs)[extra]]
    return [*path, *args, *(extra if kind == "number" else [])]


def _listing(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


@pytest.mark.slow
@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(case=_cases())
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(case, files, tmp_path):
    kind, path, extra, what = case
    work = tmp_path / "work"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    argv = _prepare(kind, path, extra, files, work)
    before = (_listing(files), _listing(work))
    res = CliRunner().invoke(main, argv, catch_exceptions=True)
    label = f"rfwm {' '.join(argv)}"
    assert res.exception is None or isinstance(res.exception, SystemExit), f"{label}: {res.exception!r}"
    assert res.exit_code == 2, f"{label}: exit {res.exit_code}: {res.output}"
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), f"{label}: {res.stderr!r}"
    assert "Traceback" not in res.output
    assert (_listing(files), _listing(work)) == before, f"{label}: left files behind"


def test_every_command_has_cases():
    """Each command is reached by the generated cases, and each takes an option or file that
    it must refuse beyond an unknown option (except those with no options at all)."""
    assert all(_bad_options(p, Path(".")) for p in COMMANDS)
    uncovered = [
        p
        for p in COMMANDS
        if _output_param(p) is None
        and not _bad_numbers(p)
        and len(_bad_options(p, Path("."))) < 2
        and any(not (isinstance(q, click.Option) and q.is_flag) and q.name != "help" for q in COMMANDS[p].params)
    ]
    assert not uncovered, f"commands without generated bad input: {uncovered}"


def test_usage_error_is_one_line():
    res = CliRunner().invoke(main, ["example-csi", "--steps", "many", "-o", "x.npz"])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and res.stderr.startswith("error: ")


def test_broken_checkpoint_names_the_file(tmp_path):
    import torch

    bad = tmp_path / "broken.pt"
    torch.save({"format": "rfwm-dqn/1", "config": {"no_such_field": 1}, "q": {}}, bad)
    from rfwm.baselines.dqn import load_dqn
    from rfwm.infra.errors import InputError

    with pytest.raises(InputError, match="broken.pt"):
        load_dqn(bad)
    nan = tmp_path / "nan.pt"
    torch.save({"format": "rfwm-dqn/1", "config": {}, "q": {"w": torch.tensor([float("nan")])}}, nan)
    with pytest.raises(InputError, match="NaN"):
        load_dqn(nan)
