"""Fuzz: the command line with hostile option values and files.

Hypothesis picks a command and fills its options from values an attacker (or a typo) would
give: NaN, infinities, numbers beyond every bound, negative counts, unknown names, escape
sequences, outputs that are the inputs, existing files, directories, missing folders; the
files are a good log, a damaged one, a hostile model. ``main()`` runs in-process (fast) and
:func:`hostile_fixtures.run_cli` holds every outcome to the contract: an allowed status,
exit 2 with one clean line, no traceback, nothing raw on the terminal, no input changed.
A few cases run as real subprocesses, where a finaliser's traceback at exit would show.
"""

from __future__ import annotations

import contextlib
import functools
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hostile_fixtures import (
    KS,
    Ran,
    cases,
    check_contract,
    device_node,
    fuzz_settings,
    model_text,
    rng,
    run_cli,
)
from readlog_fixtures import log_bytes, signals

KS_TOPICS = {"/plant/y": 2, "/plant/u": 2, "/plant/x": 3, "/controller/xc": 3}

FLOATS = [
    "nan",
    "inf",
    "-inf",
    "0",
    "-1",
    "1e-300",
    "1e300",
    "1e-9",
    "0.5",
    "abc",
    "",
    "1" + "0" * 400,
]
SMALL_INTS = ["0", "-1", "1", "7", "300", "abc", "1e3", "18446744073709551616"]
TOPICS = [
    "/plant/y",
    "/plant/y:data",
    ":",
    "/nope",
    "/plant/y:data.x",
    "/plant/y:",
    "\x1b[2J",
    "/plant/x",
]


@functools.cache
def files(root: Path) -> dict[str, Path]:
    root.mkdir(parents=True, exist_ok=True)
    good = root / "good.mcap"
    good.write_bytes(log_bytes(signals(80, seed=9, topics=KS_TOPICS), chunk_size=1500))
    raw = bytearray(good.read_bytes())
    for pos in range(len(raw) // 3, len(raw), 997):  # the first chunks (channels) intact
        raw[pos] ^= 0x55
    damaged = root / "damaged.mcap"
    damaged.write_bytes(bytes(raw[: len(raw) * 3 // 4]))
    evil = root / "evil.toml"
    evil.write_text(model_text(name='name = "\\u001b]0;x\\u0007"'))
    csv = root / "d.csv"
    csv.write_text("a,b\n" + "\n".join(f"{i},{i * 0.5}" for i in range(30)) + "\n")
    existing = root / "existing.json"
    existing.write_text("{}\n")
    if not (root / "fifo.out").exists():
        os.mkfifo(root / "fifo.out")
        device_node(root / "null.out", 3)
        device_node(root / "full.out", 7)
    return {"good": good, "damaged": damaged, "evil": evil, "csv": csv, "existing": existing}


def _output(draw: st.DrawFn, reads: list[str], root: Path, suffix: str) -> str:
    """An output path: new, one of the command's inputs, an existing file, a directory, a
    device node or a FIFO (never replaced, whatever ``--force`` says)..."""
    choice = draw(
        st.sampled_from(
            ["fresh", "input", "existing", "dir", "missing-dir", "device", "full", "fifo"]
        )
    )
    reads = [r for r in reads if Path(r).is_absolute()] or [str(root / "fresh.out")]
    return str(
        {
            "fresh": root / f"out-{draw(st.integers(0, 10**6))}.{suffix}",
            "input": Path(draw(st.sampled_from(reads))),
            "existing": root / "existing.json",
            "dir": root,
            "missing-dir": root / "nowhere" / f"x.{suffix}",
            "device": root / "null.out",
            "full": root / "full.out",
            "fifo": root / "fifo.out",
        }[choice]
    )


def _attacker(draw: st.DrawFn) -> list[str]:
    out: list[str] = []
    for flag in ("--sensors", "--actuators"):
        if draw(st.integers(0, 3)) == 0:
            values = ["all", "none", "0", "1,0", "7", "-1", "x", "", " ", ",", "0,,1", "0,"]
            out += [flag, draw(st.sampled_from(values))]
    if draw(st.integers(0, 3)) == 0:
        out += ["--estimate", draw(st.sampled_from(["predictor", "filter", "smoother", "x"]))]
    if draw(st.integers(0, 3)) == 0:
        out += ["--lag", draw(st.sampled_from(["0", "-1", "3", "10001", "1000000000", "x"]))]
    return out


def _theory(draw: st.DrawFn) -> list[str]:
    out: list[str] = []
    for flag in ("--epsilon", "--min-residual", "--unit-circle-tol"):
        if draw(st.booleans()):
            out += [flag, draw(st.sampled_from(FLOATS))]
    if draw(st.booleans()):
        out += [
            "--horizon",
            draw(st.sampled_from(["0", "-3", "100", "5000", "1000000000000", "x"])),
        ]
    return out


@st.composite
def command(draw: st.DrawFn, root: Path) -> tuple[list[str], list[Path], tuple[int, ...]]:
    f = files(root)
    commands = ["check", "audit", "audit", "record", "import", "identify", "batch"]
    which = draw(st.sampled_from([*commands, "exposure", "robustness"]))
    ok: tuple[int, ...] = (0, 2)
    model = str(
        draw(st.sampled_from([KS, f["evil"], f["csv"], root / "none.toml", "three-tank-KI"]))
    )
    if which == "check":
        args = ["check", model, *_attacker(draw), *_theory(draw)]
        args += ["--json"] if draw(st.booleans()) else []
    elif which == "robustness":
        draws = draw(st.sampled_from(["1", "2", "0", "-1", "10001", "x"]))
        args = ["robustness", model, "--draws", draws]
        if draw(st.booleans()):
            args += ["--levels", draw(st.sampled_from(["0.1", "0", "2", "nan", "1e-3,0.3", "x"]))]
        if draw(st.integers(0, 3)) == 0:
            args += ["--identify", draw(st.sampled_from(["20", "0", "1e300", "10000001", "x"]))]
        if draw(st.booleans()):
            args += ["--json", _output(draw, [model], root, "json")]
        if draw(st.booleans()):
            args.append("--force")
    elif which == "exposure":
        args = ["exposure", model, "--workers", draw(st.sampled_from(["1", "0", "-3", "64"]))]
        if draw(st.booleans()):
            args += ["--estimate", draw(st.sampled_from(["predictor", "all", "smoother"]))]
        if draw(st.booleans()):
            args += ["--lag", draw(st.sampled_from(["0", "-1", "3", "10001", "x"]))]
        if draw(st.booleans()):
            args += ["--json", _output(draw, [model], root, "json")]
        if draw(st.booleans()):
            args.append("--force")
        args += _theory(draw)
    elif which == "audit":
        log = str(f[draw(st.sampled_from(["good", "damaged", "csv"]))])
        args = ["audit", log]
        if draw(st.booleans()):
            args += ["--model", model]
        for flag in ("--measurement", "--controller-state", "--actuator"):
            if draw(st.integers(0, 3)) == 0:
                args += [flag, draw(st.sampled_from(TOPICS))]
        for flag in ("--start", "--end", "--sample-time"):
            if draw(st.integers(0, 2)) == 0:
                args += [flag, draw(st.sampled_from(FLOATS))]
        if draw(st.integers(0, 2)) == 0:
            args += [
                "--estimators",
                draw(st.sampled_from(["kalman", "replica,observer", "", "x", ",,"])),
            ]
        if draw(st.integers(0, 3)) == 0:
            args += ["--cross-check", draw(st.sampled_from(["-1", "0", "5", "100000000000"]))]
        if draw(st.integers(0, 3)) == 0:
            args += ["--time", draw(st.sampled_from(["log", "publish", "header", "x"]))]
        args += _attacker(draw)
        for flag, suffix in (("--json", "json"), ("--report", "md"), ("--rrd", "rrd")):
            if draw(st.integers(0, 3 if flag == "--json" else 8)) == 0:
                reads = [log] + ([model] if "--model" in args else [])
                args += [flag, _output(draw, reads, root, suffix)]
        for flag, status in (("--fail-on-leak", 3), ("--fail-on-mismatch", 4), ("--force", 0)):
            if draw(st.integers(0, 3)) == 0:
                args.append(flag)
                ok += (status,)
        args += _theory(draw)
    elif which == "record":
        steps = draw(st.sampled_from(["1", "50", "0", "-1", "4294967296", "4294967297", "x"]))
        args = ["record", model, "-o", _output(draw, [model], root, "mcap"), "--steps", steps]
        if draw(st.booleans()):
            args += [
                "--t0-ns",
                draw(
                    st.sampled_from(["0", "-5", "18446744073709551615", "9223372036854775807", "x"])
                ),
            ]
        if draw(st.booleans()):
            args += ["--seed", draw(st.sampled_from(SMALL_INTS))]
        if draw(st.booleans()):
            args += ["--encoding", draw(st.sampled_from(["json", "ros2", "protobuf", "xml"]))]
        if draw(st.booleans()):
            args.append("--force")
    elif which == "import":
        src = str(f[draw(st.sampled_from(["csv", "good", "evil"]))])
        args = [
            "import",
            src,
            "-o",
            _output(draw, [src], root, "mcap"),
            "--y",
            draw(st.sampled_from(["a", "b", "a,b", "", "zz"])),
        ]
        args += ["--sample-time", draw(st.sampled_from(FLOATS))]
        if draw(st.booleans()):
            args += [
                "--start-time",
                draw(
                    st.sampled_from(
                        ["0", "2024-01-01T00:00:00Z", "-1", "99999999999999999999", "x"]
                    )
                ),
            ]
        if draw(st.booleans()):
            args += ["--y-offset", draw(st.sampled_from(["1", "nan", "1,2", "1,2,3", "x"]))]
        if draw(st.booleans()):
            args.append("--force")
    elif which == "identify":
        log = str(f[draw(st.sampled_from(["good", "damaged"]))])
        args = ["identify", log, "-o", _output(draw, [log], root, "toml")]
        if draw(st.integers(0, 2)) == 0:
            args += ["--from-io"]
        if draw(st.integers(0, 2)) == 0:
            args += ["--order", draw(st.sampled_from(["0", "1", "3", "101", "-2", "x"]))]
        if draw(st.booleans()):
            args += ["--y-offset", draw(st.sampled_from(["0,0", "nan,1", "1", "x"]))]
        if draw(st.booleans()):
            args.append("--force")
    else:
        logs = [
            str(f[k])
            for k in draw(
                st.lists(st.sampled_from(["good", "damaged", "csv"]), min_size=1, max_size=3)
            )
        ]
        args = [
            "batch",
            *logs,
            "--out",
            str(root / f"batch-{draw(st.integers(0, 3))}"),
            "--jobs",
            "1",
        ]
        if draw(st.booleans()):
            args += ["--model", model]
        for flag, status in (("--force", 0), ("--strict", 5)):
            if draw(st.booleans()):
                args.append(flag)
                ok += (status,)
        args += _theory(draw)
    # every fixture the command may read, and the existing output unless --force allows it
    inputs = [f["good"], f["damaged"], f["evil"], f["csv"], Path(KS)]
    inputs = [p for p in inputs if str(p) in args or p == Path(KS)]
    if "--force" not in args:
        inputs.append(f["existing"])
    return args, inputs, ok


@fuzz_settings(300)
@given(st.data())
def test_hostile_command_lines_keep_the_contract(
    tmp_path_factory: pytest.TempPathFactory, data: st.DataObject
) -> None:
    root = Path(tmp_path_factory.getbasetemp()) / "fuzz-cli"
    args, inputs, ok = data.draw(command(root))
    with contextlib.chdir(root):  # a relative output lands in the scratch folder
        run_cli(args, inputs, ok=ok)
    # device nodes and FIFOs named as outputs are never replaced
    for node in ("null.out", "full.out"):
        assert stat.S_ISCHR(os.stat(root / node).st_mode)
    assert stat.S_ISFIFO(os.stat(root / "fifo.out").st_mode)


def test_random_argument_vectors_never_trace_back(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Arguments drawn from every option of every command, in any order (run in a scratch
    folder: a word taken as an output path is written there)."""
    from confaudit.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    options = {
        name: [s for a in p._actions for s in a.option_strings if s not in ("-h", "--help")]
        for name, p in sub.choices.items()  # type: ignore[attr-defined]
        # kernels: --build is minutes of the other commands, each fuzzed here on its own
        if name not in ("demo", "view", "defend", "exposure", "kernels")
    }
    monkeypatch.chdir(tmp_path)
    g = rng(8)
    words = [*FLOATS, *SMALL_INTS, *TOPICS, KS, "--", "-", "-x"]
    for _ in range(cases(300)):
        name = str(g.choice(sorted(options)))
        argv = [name]
        for _ in range(int(g.integers(0, 6))):
            flag = options[name] and g.random() < 0.5
            argv.append(str(g.choice(options[name])) if flag else str(g.choice(words)))
        run_cli(argv, [Path(KS)], ok=(0, 2, 3, 4, 5))


def _subprocess(args: list[str]) -> Ran:
    proc = subprocess.run(
        [sys.executable, "-m", "confaudit", *args], capture_output=True, text=True, timeout=300
    )
    return Ran(proc.returncode, proc.stdout, proc.stderr)


@pytest.mark.slow
def test_a_few_hostile_cases_as_real_processes(tmp_path: Path) -> None:
    f = files(tmp_path / "p")
    fifo = tmp_path / "f.mcap"
    os.mkfifo(fifo)
    for args in (
        ["audit", str(fifo)],
        ["audit", str(f["good"]), "--json", str(f["good"])],
        ["check", str(f["evil"]), "--horizon", "1000000000000"],
        ["batch", str(f["damaged"]), str(fifo), "--out", str(tmp_path / "o"), "--scheduler", "x"],
        ["import", str(f["csv"]), "-o", str(f["csv"]), "--y", "a", "--sample-time", "1e-300"],
    ):
        ran = _subprocess(args)
        check_contract(ran, args)
        assert ran.status == 2, (args, ran.err)
    ran = _subprocess(["audit", str(f["damaged"]), "--model", KS])
    check_contract(ran, ["audit"], ok=(0,))
    assert "damage" in ran.out
