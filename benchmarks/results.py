"""Benchmark results as JSON, and ``benchmarks/RESULTS.md`` rendered from them.

Each ``benchmarks/bench_<name>.py`` runs its ``main()`` inside :func:`capture`, which passes
everything the benchmark prints through to the terminal and, when the run ends normally,
stores the printed Markdown as ``benchmarks/results/<name>.json``::

    {"name": "env", "title": "...", "command": "...", "date": "2026-12-15", "host": "...",
     "blocks": [{"kind": "text", "text": "..."},
                {"kind": "table", "title": "...", "columns": [...], "rows": [[...], ...]}]}

Table cells are kept as the strings the benchmark printed (units and rounding included), so
the JSON is the table, not a re-formatting of it. A ``--quick`` run is stored as
``<name>-quick.json`` and is not rendered. The experiment tables (closed-loop metrics,
resilience, transfer, W-JEPA evaluation) come from ``rfwm`` commands rather than from a
benchmark script; they live in ``results/experiments_<name>.json`` in the same format, with
the command that produced them.

``python benchmarks/results.py`` (run by ``make bench`` after the benchmarks) renders every
known result file, in a fixed order, with the notes and the goal checks of its section, into
``benchmarks/RESULTS.md``. Goal checks are computed from the tables, so they always describe
the numbers printed above them.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import platform
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

HERE = Path(__file__).resolve().parent
RESULTS_DIR = HERE / "results"
RESULTS_MD = HERE / "RESULTS.md"


# --------------------------------------------------------------------------- parsing and capture


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def parse_markdown(text: str) -> list[dict]:
    """Split printed Markdown into text and table blocks.

    A table is a ``| a | b |`` header line followed by a ``|---|`` separator and its rows;
    its title is the nearest preceding ``### `` heading. Top-level ``#`` headings are dropped
    (the rendered file has its own), other non-empty lines become text paragraphs.
    """
    blocks: list[dict] = []
    lines = text.splitlines()
    title = ""
    para: list[str] = []

    def flush():
        if para:
            blocks.append({"kind": "text", "text": "\n".join(para)})
            para.clear()

    i = 0
    while i < len(lines):
        line = lines[i].rstrip()
        if line.startswith("|") and i + 1 < len(lines) and re.match(r"^\|\s*-{3}", lines[i + 1]):
            flush()
            table = {"kind": "table", "title": title, "columns": _cells(line), "rows": []}
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                table["rows"].append(_cells(lines[i]))
                i += 1
            blocks.append(table)
            title = ""
            continue
        if line.startswith("### "):
            flush()
            title = line[4:].strip()
        elif line.startswith("#"):
            flush()
        elif not line.strip():
            flush()
        else:
            para.append(line)
        i += 1
    flush()
    return blocks


def host_description() -> str:
    """One line naming the machine a benchmark ran on."""
    cpu = platform.processor() or platform.machine()
    return f"{cpu}, {os.cpu_count()} vCPU, {platform.system()} {platform.release()}, Python {platform.python_version()}"


class _Tee(io.TextIOBase):
    def __init__(self, stream):
        self.stream, self.buffer_ = stream, io.StringIO()

    def write(self, s):
        self.buffer_.write(s)
        return self.stream.write(s)

    def flush(self):
        self.stream.flush()


@contextlib.contextmanager
def capture(name: str, command: str | None = None):
    """Run a benchmark's ``main()`` inside this to store its printed tables as JSON.

    Example: ``with capture("env"): main()`` writes ``benchmarks/results/env.json``
    (``env-quick.json`` when ``--quick`` is among the arguments).
    """
    tee = _Tee(sys.stdout)
    sys.stdout = tee
    try:
        yield
    finally:
        sys.stdout = tee.stream
    quick = "--quick" in sys.argv[1:]
    doc = {
        "name": name,
        "title": SECTIONS[name].title if name in SECTIONS else name,
        "command": command or " ".join([".venv/bin/python", f"benchmarks/{Path(sys.argv[0]).name}", *sys.argv[1:]]),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "host": host_description(),
        "blocks": parse_markdown(tee.buffer_.getvalue()),
    }
    save(doc, RESULTS_DIR / f"{name}{'-quick' if quick else ''}.json")


def save(doc: dict, path: Path) -> None:
    """Write one result file atomically (temp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    os.replace(tmp, path)


# --------------------------------------------------------------------------- goal checks


def number(cell: str) -> float:
    """The first number of a printed cell: ``"12.1x"`` -> 12.1, ``"1 634 ± 167"`` -> 1634."""
    m = re.search(r"-?\d[\d ]*(?:\.\d+)?", cell.replace("−", "-"))
    if m is None:
        raise ValueError(f"no number in {cell!r}")
    return float(m.group(0).replace(" ", ""))


def tables(doc: dict) -> list[dict]:
    return [b for b in doc["blocks"] if b["kind"] == "table"]


def rows_where(doc: dict, **match: str) -> list[dict]:
    """Rows (as column -> cell dicts) of every table whose cells contain the given substrings."""
    out = []
    for t in tables(doc):
        for r in t["rows"]:
            d = dict(zip(t["columns"], r))
            if all(any(v in d.get(k, "") for k in d if k.startswith(col)) for col, v in match.items()):
                out.append(d)
    return out


def text_of(doc: dict) -> str:
    return "\n".join(b["text"] for b in doc["blocks"] if b["kind"] == "text")


Goal = tuple[str, str, bool]  # goal, measured, met


def _ratio_goal(doc, goal, threshold, *, col="ratio", **match) -> Goal:
    rows = rows_where(doc, **match)
    if not rows:
        return goal, "not measured in this run", False
    vals = [number(r[col]) for r in rows]
    lo, hi = min(vals), max(vals)
    measured = f"{lo:g}×" if lo == hi else f"{lo:g}–{hi:g}× ({len(vals)} rows)"
    return goal, measured, lo >= threshold


def goals_representations(doc: dict) -> list[Goal]:
    out = []
    for heap in ("fresh interpreter", "warm"):
        out.append(
            _ratio_goal(
                doc,
                f"spectrogram, 384 ch, τ=128, L=64: ≥ 15× faster than `scipy.signal.stft` (heap: {heap})",
                15,
                heap=heap,
            )
        )
    out.append(
        _ratio_goal(doc, "spectrogram no slower than single-thread `torch.stft` (every τ, L)", 1, anchor="torch.stft")
    )
    out.append(
        _ratio_goal(
            doc,
            "streaming push ≥ 5× faster than recomputing the window with scipy",
            5,
            case="streaming push",
            anchor="scipy.signal.spectrogram",
        )
    )
    out.append(
        _ratio_goal(
            doc,
            "H0+H1 diagrams τ=128 m=10 ≥ 8× faster than ripser",
            8,
            case="diagrams tau=128 m=10",
            anchor="ripser.ripser",
        )
    )
    out.append(
        _ratio_goal(
            doc,
            "H0+H1 diagrams τ=128 m=10 faster than giotto-ph (1 thread)",
            1,
            case="diagrams tau=128 m=10",
            anchor="giotto-ph",
        )
    )
    out.append(_ratio_goal(doc, "20×20 persistence image ≥ 20× faster than persim (every τ, m)", 20, case="PI 20x20"))
    rows = rows_where(doc, case="window -> PI tau=128 m=10")
    if rows:
        ms = number(rows[0]["rfwm ms"])
        out.append(("whole window → persistence image at τ=128 m=10 ≤ 1 ms", f"{ms:g} ms", ms <= 1.0))
    return out


def goals_wjepa(doc: dict) -> list[Goal]:
    out = []
    for r in rows_where(doc, anchor="1 ms budget"):
        ms = number(r[next(k for k in r if k.startswith("rfwm ms (best"))])
        rep = r["case"].split(":")[0]
        out.append((f"{rep}: representation update + encode + forecast ≤ 1 ms per control step", f"{ms:g} ms", ms <= 1))
    return out


def goals_channel(doc: dict) -> list[Goal]:
    out = []
    rows = rows_where(doc, case="atlas query, one pose")
    if rows:
        ms = number(rows[0]["ms per pose"])
        out.append(("atlas query ≤ 0.1 ms per pose", f"{ms:g} ms", ms <= 0.1))
    m = re.search(r"median NMSE (-?[\d.]+) dB", text_of(doc))
    if m:
        db = float(m.group(1))
        out.append(("atlas vs direct solve at off-grid road poses: median NMSE ≤ −25 dB", f"{db:g} dB", db <= -25))
    m = re.search(r"worst NMSE (-?[\d.]+) dB", text_of(doc))
    if m:
        db = float(m.group(1))
        out.append(("atlas vs direct solve at off-grid road poses: worst NMSE ≤ −10 dB", f"{db:g} dB", db <= -10))
    return out


def goals_env(doc: dict) -> list[Goal]:
    rows = rows_where(doc, case="env.step + PID controller")
    if not rows:
        return []
    sps = number(rows[0]["steps/s"])
    return [("≥ 300 env steps/s including render, T_θ, CSI query and p_t", f"{sps:g} steps/s", sps >= 300)]


def goals_closed_loop(doc: dict) -> list[Goal]:
    out = []
    for line in text_of(doc).splitlines():
        m = re.match(r"One whole E1 lap, (proposed)( \(|, no overlap)?.*?= ([\d.]+)x real time", line)
        if m and m.group(2) == " (":
            rt = float(m.group(3))
            out.append(
                ("one E1 lap with every model in the loop ≥ 10× real time", f"{rt:g}× (fastest of 3 runs)", rt >= 10)
            )
    return out


def goals_link(doc: dict) -> list[Goal]:
    nr = [r for r in tables(doc)[0]["rows"] if r[0].startswith("nr link")] if tables(doc) else []
    if not nr:
        return []
    worst = max(number(r[1]) for r in nr)
    return [("NR link layer ≤ 0.2 ms per control step (worst payload)", f"{worst:g} ms", worst <= 0.2)]


def goals_startup(doc: dict) -> list[Goal]:
    out = []
    for t in tables(doc):
        exits = [number(r[2]) for r in t["rows"] if r[1] == "exit" and "empty numba cache" not in r[0]]
        steps = [number(r[2]) for r in t["rows"] if r[1] == "first step"]
        if exits:
            worst = max(exits)
            out.append(("first result of a command after set-up ≤ 3 s (slowest)", f"{worst:g} s", worst <= 3.0))
        if steps:
            worst = max(steps)
            out.append(("`rfwm closed-loop` first step ≤ 2 s (slowest controller)", f"{worst:g} s", worst <= 2.0))
    return out


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class Section:
    title: str
    notes: str = ""
    goals: Callable[[dict], list[Goal]] = field(default=lambda doc: [])


SECTIONS: dict[str, Section] = {
    "representations": Section(
        "Representations: spectrogram and persistence kernels (`benchmarks/bench_representations.py`)",
        """\
Every row is one case measured in the same run, single-threaded, with a correctness check of
that very case ('check'). The anchor and the rfwm call of a row are timed in alternating
~10 ms blocks (the first call of each block not counted), so both see the same phases of the
host and both run warm; medians. Streaming-push rows time whole blocks of 64 pushes and report
the median over blocks of the mean per push, so the sliding DFT's exact re-anchoring (once
every 64 pushes) is paid for.

**Heap.** glibc hands large freed blocks back to the kernel and adapts its thresholds to what
the process allocated before. `scipy.signal.stft` with its defaults allocates ~5 MB of
temporaries per call at τ = 128, L = 64; in a process with glibc's defaults every call
page-faults all of them again (the page faults per call are counted over 50 calls after the
timing, so in steady state). The tables run with a *warm heap* (`mallopt`: freed memory kept,
no side page-faults: the anchors' best case); the goal row is measured in this warm process
and in a fresh interpreter with glibc's defaults, the way a user's script calls `stft`.

**The floor under the warm-heap 15×.** The goal case is 1152 length-64 complex transforms
(384 channels × 3 segments). The table "The goal case against bare FFTs" times the fastest
FFTs installed on exactly those segments, as one contiguous batch, one thread, FFT only (no
window, no power, no output layout). rfwm's whole spectrogram (window, transform, power and
the (C, n_freq, n_seg) layout) takes about as long as MKL's bare complex128 transform. 15×
over a warm-heap `stft` needs less time than that transform alone, and float32 arithmetic
misses the per-bin rtol 1e-5 accuracy contract (a float32 transform is off in near-empty
bins), so that reading of the goal is below the floor of every FFT at hand at the contract's
accuracy. Against `stft` as a script runs it (glibc's defaults), the goal is met.

Compare ratios, not milliseconds, across machines: the host's speed drifts by up to ~2×
within an hour, which is why each row pairs its anchor and rfwm call in the same blocks.""",
        goals_representations,
    ),
    "channel": Section(
        "Channel: Sionna RT direct solves vs the atlas (`benchmarks/bench_channel.py`)",
        """\
Every solve runs Dr.Jit on one thread with at most 50 receivers per `PathSolver` call, which
makes solves and atlas builds reproducible to the bit and keeps Sionna's per-call path buffer
from overflowing (see the channel guide, `docs/channel.md`); the anchor runs the same way.
The query is single-threaded numba. Times are medians (direct: 10 single-pose solves; query:
2000 single queries).

Batched solving costs far more per robot position than a lone query: the cost grows with
receivers × rays (200 000 rays per AP, because 50 000 miss paths that matter: 90th-percentile
NMSE −28 dB against a 10⁶-ray reference, against −79 dB at 200 000). Where a strong path
appears or vanishes between nodes (a reflection point leaving a face, a shadow edge), the
build locates the boundary line by bisection and the query keeps the path on its side only;
without that the worst pose-site pair is above 0 dB.""",
        goals_channel,
    ),
    "env": Section(
        "Environment: RoadLoop-v0 step rate (`benchmarks/bench_env.py`)",
        """\
Single-threaded; medians of 7 blocks of 200–500 calls. The camera draws the ground only
outside the road texture (a frame of four boxes): TinyRenderer shades every covered pixel of
every layer, so a full ground box under the textured quad would cost render time for pixels
nobody sees; the frames are bit-identical either way (tested at the texture's edge). In the
closed loop the camera is rendered only for the frames that are sent.""",
        goals_env,
    ),
    "cjepa": Section(
        "C-JEPA speed (`benchmarks/bench_cjepa.py`)",
        """\
Act latency: observe(image) + act() of the online agent, median of 500 calls (1 torch thread).
Training: median of 6 updates (batch 16 × 32 steps, 3.4 M parameters).""",
        lambda doc: [],
    ),
    "wjepa": Section(
        "W-JEPA speed (`benchmarks/bench_wjepa.py`)",
        """\
Per-step rows are medians over 300 consecutive steps of a collected E1 lap, measured in 5
rounds, each from its own freshly warmed state: the best round's median (the `timeit`
convention) and the median over all rounds' steps. The network step is one numba call
(`rfwm.wjepa.fast_step.FastPredictor`: im2col + BLAS convolutions, transposed-weight linear
layers, one-hot (h, z) conditioning as weight-row gathers; equal to `predict_power` to float32
rounding, tested) and, for the persistence image, one numba call for the three sites' diagrams
and images (`rfwm.StreamingPersistenceImages`). What the persistence-image step spends: the
three sites' diagrams (~40 µs each at N = 60) and images (~23 µs each), the network's
convolutions and its 2 307 × 256 head (2.4 MB of float32 weights read every step).""",
        goals_wjepa,
    ),
    "closed_loop": Section(
        "Closed-loop speed (`benchmarks/bench_closed_loop.py`)",
        """\
600 steps of an E1 lap, seed 0, shipped models, after a 20-step warm-up run of the same
controller in the same process; each controller's timed run is made 3 times (fresh env and
controller, same trajectory), and the table shows the fastest and the median ratio of the
three. Camera frame = render + T_θ, counted only for the frames the loop renders; "CPU ms" is
the process CPU time per step. "proposed" runs with its default overlap: C-JEPA's imagination
for the next forecast runs on a second thread while the robot's physics step runs (so its CPU
time counts both threads, the worker's polling included, and its "plan" does not contain
the imagination); "proposed, no overlap" is the same controller on one thread, the same run
bit for bit. Torch and BLAS at 1 thread throughout. Then the goal's own case: one whole E1
lap, 3 runs each, alternating the two. The PID controller, which runs no network, gauges the
host's speed in the same run.

Where the time goes (instrumented, ms per step, one thread): physics ~0.52 (7 substeps), half
a camera frame ~0.65 (TinyRenderer ~240 ns per pixel, independent of the scene's objects),
imagination ~0.4 (off the critical path with the overlap), half an encoder pass ~0.27, W-JEPA
forecast ~0.15, the rest is channel, power, reward and the loop's glue. PyBullet's solver and
TinyRenderer are the floor on the main thread.""",
        goals_closed_loop,
    ),
    "link": Section(
        "Link layer per control step (`benchmarks/bench_link.py`)",
        """\
One uplink packet and the 64-bit downlink action per step, on the serving AP's channel along
the start of the E1 lap; the NR link is one numba call per packet (EESM per MCS, link
adaptation, segmentation, HARQ) on lookup tables built once from Sionna SYS / PHY and cached
on disk. The ideal link is payload / Shannon rate.""",
        goals_link,
    ),
    "startup": Section(
        "Start-up: commands as whole processes (`benchmarks/bench_startup.py`)",
        """\
Each command is started as a user starts it and timed to its first result: the process's exit
for the single-result commands, the first closed-loop step (its step bar appearing) for
`rfwm closed-loop` on the cached E1 atlas. Medians after one untimed run, with the kernels
compiled by `rfwm warmup` (what `make demo` and `make test` run after the set-up); `--cold`
adds the representations with an empty numba cache (what a first call cost without it: about
35 s for `rfwm spectrogram` and 19 s for `rfwm persistence-image` on an idle host). Each
command imports only its own module (the command table is lazy), so `rfwm spectrogram` loads
neither torch nor the simulators. The PID closed loop reaches its first step within the goal;
the proposed controller's first step needs torch (its import alone costs 1.2-2.4 CPU seconds
here), its C-JEPA and W-JEPA checkpoints and the cached machine code of their numba fast paths:
that is its floor as long as the networks are loaded through torch.""",
        goals_startup,
    ),
    "experiments_cjepa": Section("Shipped C-JEPA, DQN and CarRacing pretraining", goals=lambda doc: []),
    "experiments_wjepa": Section("W-JEPA: held-out power prediction", goals=lambda doc: []),
    "experiments_closed_loop": Section("Closed loop: energy and completion (E1–E6)", goals=lambda doc: []),
    "experiments_resilience": Section("Adaptive resilience (E7, E8)", goals=lambda doc: []),
    "experiments_sweeps": Section("Sweeps (`rfwm sweep`)", goals=lambda doc: []),
}


# --------------------------------------------------------------------------- rendering


def render_table(block: dict) -> str:
    out = []
    if block.get("title"):
        out += [f"### {block['title']}", ""]
    cols = block["columns"]
    out.append("| " + " | ".join(cols) + " |")
    out.append("|" + "---|" * len(cols))
    out += ["| " + " | ".join(r) + " |" for r in block["rows"]]
    return "\n".join(out)


def render_section(name: str, doc: dict) -> str:
    sec = SECTIONS.get(name, Section(doc.get("title", name)))
    parts = [
        f"## {doc.get('title') or sec.title}",
        f"Produced by `{doc['command']}` on {doc['date']}; host: {doc['host']}.",
    ]
    for b in doc["blocks"]:
        parts.append(render_table(b) if b["kind"] == "table" else b["text"])
    if sec.notes:
        parts.append(sec.notes)
    goals = sec.goals(doc)
    if goals:
        lines = ["| goal | measured | status |", "|---|---|---|"]
        lines += [f"| {g} | {m} | {'**met**' if ok else '**not met**'} |" for g, m, ok in goals]
        parts.append("Goals, checked on the tables above:\n\n" + "\n".join(lines))
    return "\n\n".join(parts)


HEADER = """\
# Benchmark results

The current tables of every benchmark (`make bench`) and of the experiments that
produced the shipped models and the reported metrics. This file is generated by
`benchmarks/results.py` from `benchmarks/results/*.json`: edit those (or rerun a
benchmark), not this file. Each section names the command and the machine that produced
it. Single-threaded throughout unless a row says otherwise."""


def order(results_dir: Path) -> list[str]:
    known = [n for n in SECTIONS if (results_dir / f"{n}.json").exists()]
    extra = sorted(
        p.stem for p in results_dir.glob("*.json") if p.stem not in SECTIONS and not p.stem.endswith("-quick")
    )
    return known + extra


def render(results_dir: Path = RESULTS_DIR) -> str:
    sections = [HEADER]
    for name in order(results_dir):
        doc = json.loads((results_dir / f"{name}.json").read_text(encoding="utf-8"))
        sections.append(render_section(name, doc))
    return "\n\n".join(sections).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="Render benchmarks/RESULTS.md from benchmarks/results/*.json.")
    ap.add_argument("--results", type=Path, default=RESULTS_DIR, help="directory of the result JSON files")
    ap.add_argument("-o", "--output", type=Path, default=RESULTS_MD, help="Markdown file to write")
    ap.add_argument("--check", action="store_true", help="exit 1 if the output file is not up to date")
    args = ap.parse_args(argv)
    text = render(args.results)
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.exists() else ""
        return 0 if current == text else 1
    tmp = args.output.with_suffix(".md.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, args.output)
    print(f"wrote {args.output} ({len(order(args.results))} sections)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
