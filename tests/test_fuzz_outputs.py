"""Fuzz: output paths and faults during a write (docs/commands.md, "Outputs and inputs",
exit statuses).

Output paths. Seeded commands whose outputs (one or two) are drawn from a directory of
hazards: an existing file, the command's own inputs and links to them, the files of a bag
being read, a device node of the test's own (:func:`hostile_fixtures.device_node`), a
directory, a FIFO, links to all of these, a dangling link, a path under a regular file,
and new paths (two of which may be one file). The contract: exit 0 or exit 2 with one
line; exit 2 whenever an output is not a regular file or a new path, is an input, is
named twice, or exists without ``--force``; nothing that existed is changed unless it was
an output the command was allowed to replace; a refused command leaves no file.

Faults. Commands in a subprocess under a random ``RLIMIT_FSIZE``, or sent SIGINT/SIGTERM
at a random moment once their write has begun: exit 0, 2 (one line), 130 or 143;
afterwards the output is absent or whole (a log that reads, a JSON document that parses), and no temporary file
is left beside it.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from confaudit.logs.read import read_log
from confaudit.model.file import load_model
from hostile_fixtures import KS, KS_TEXT, cases, device_node, digest, rng, run_cli
from rosbag_fixtures import bag_of_loop, loop


@functools.cache
def _sources(root: Path) -> tuple[Path, Path]:
    """A recorded MCAP log and a ROS 2 bag directory, made once."""
    root.mkdir(parents=True, exist_ok=True)
    log = root / "log.mcap"
    run_cli(["record", KS, "-o", log, "--steps", "300"], ok=(0,))
    model = load_model(KS)
    bag = bag_of_loop(root, "ros2", "multiarray", loop(model), model.sample_time)
    return log, bag


def _hazards(d: Path, log: Path, bag: Path) -> dict[str, Path]:
    """The directory of hazards: name -> path (the inputs are copies inside ``d``)."""
    shutil.copy(log, d / "log.mcap")
    (d / "model.toml").write_text(KS_TEXT)
    shutil.copytree(bag, d / "bag")
    (db3,) = (d / "bag").glob("*.db3")
    (d / "victim.json").write_text('{"keep": true}\n')
    (d / "sub").mkdir()
    os.mkfifo(d / "fifo.json")
    device_node(d / "node.json", 3)
    full = device_node(d / "full.json", 7)
    links = {
        "link-log.json": d / "log.mcap",
        "link-model.json": d / "model.toml",
        "link-victim.json": d / "victim.json",
        "link-node.json": d / "node.json",
        "link-db3.json": db3,
        "link-dir.json": d / "sub",
        "dangling.json": d / "nowhere" / "x.json",
    }
    for name, target in links.items():
        (d / name).symlink_to(target)
    return {
        "existing": d / "victim.json",
        "log": d / "log.mcap",
        "model": d / "model.toml",
        "metadata": d / "bag" / "metadata.yaml",
        "db3": db3,
        "inside-bag": d / "bag" / "new.json",
        "node": d / "node.json",
        "full": full,
        "directory": d / "sub",
        "fifo": d / "fifo.json",
        "under-a-file": d / "victim.json" / "x.json",
        "new": d / "new.json",
        "new2": d / "sub" / "new2.json",
        "dot-new": d / "sub" / ".." / "new.json",
        **{name.removesuffix(".json"): d / name for name in links},
    }


def _snapshot(d: Path) -> dict[Path, tuple[int, int, str | None]]:
    """Every path under ``d``: its type, inode, and a regular file's digest."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(d):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            s = os.lstat(p)
            out[p] = (
                stat.S_IFMT(s.st_mode),
                s.st_ino,
                digest(p) if stat.S_ISREG(s.st_mode) else None,
            )
    return out


#: Commands and their output options; ``{in}`` is the input the command reads.
_COMMANDS = (
    ("audit", ["audit", "{log}", "--model", "{model}"], ["--json", "--report"]),
    ("audit-bag", ["audit", "{bag}", "--model", KS], ["--json", "--report"]),
    ("exposure", ["exposure", "{model}"], ["--json", "--report"]),
    ("record", ["record", "{model}", "--steps", "50"], ["-o"]),
)


def _refused(kind: str, targets: list[Path], inputs: list[Path], force: bool) -> str | None:
    """Why the command must be refused (exit 2), or None when it may succeed."""
    real = [Path(os.path.realpath(t)) for t in targets]
    if len(set(real)) < len(real):
        return "named twice"
    ins = {Path(os.path.realpath(p)) for p in inputs}
    for t, r in zip(targets, real, strict=True):
        if r in ins:
            return f"{t} is an input"
        if os.path.lexists(t) and not os.path.exists(t):
            continue  # dangling: may fail for its missing directory, not required to
        if os.path.exists(t) and not stat.S_ISREG(os.stat(t).st_mode):
            return f"{t} is not a regular file"
        if os.path.exists(t) and not force:
            return f"{t} exists"
    return None


def test_hostile_output_paths(tmp_path_factory: pytest.TempPathFactory) -> None:
    log, bag = _sources(Path(tmp_path_factory.getbasetemp()) / "fuzz-outputs-src")
    g = rng(41)
    for case in range(cases(24)):
        d = Path(tmp_path_factory.mktemp("outputs"))
        hazards = _hazards(d, log, bag)
        kind, template, options = _COMMANDS[case % len(_COMMANDS)]
        inputs = {"log": d / "log.mcap", "model": d / "model.toml", "bag": d / "bag"}
        args = [a.format(**{k: str(v) for k, v in inputs.items()}) for a in template]
        used = [
            inputs[k] for k in ("log", "model", "bag") if any(str(inputs[k]) == a for a in args)
        ]
        if kind == "audit-bag":
            used += sorted((d / "bag").iterdir())
        names = list(g.choice(sorted(hazards), size=len(options), replace=True))
        targets = [hazards[n] for n in names]
        for option, target in zip(options, targets, strict=True):
            # a report's figures go beside it: a report keeps to .md names
            args += [option, str(target.with_suffix(".md") if option == "--report" else target)]
        targets = [
            t.with_suffix(".md") if o == "--report" else t
            for o, t in zip(options, targets, strict=True)
        ]
        force = bool(g.random() < 0.6)
        if force:
            args.append("--force")
        why = _refused(kind, targets, used, force)
        before = _snapshot(d)
        node = os.stat(hazards["node"])
        ran = run_cli(args, [p for p in used if p.is_file()])
        shown = f"case {case}: confaudit {' '.join(args)}"
        if why is not None:
            assert ran.status == 2, f"{shown}: must be refused ({why})"
        after = _snapshot(d)
        assert not [p for p in after if p.name.endswith(".part")], f"{shown}: temporary left"
        # a forced output replaces the file it names: the link named (the file it points
        # to is untouched) or the regular file it resolves to
        allowed: set[Path] = set()
        if ran.status == 0 and force:
            allowed = {Path(os.path.abspath(t)) for t in targets}
            allowed |= {Path(os.path.realpath(t)) for t in targets}
        for p, was in before.items():
            if p in allowed or (Path(os.path.realpath(p)) in allowed and was[0] == stat.S_IFREG):
                continue
            assert after.get(p) == was, f"{shown}: {p} changed"
        if ran.status == 2:
            assert set(after) == set(before), (
                f"{shown}: refused, but wrote {set(after) - set(before)}"
            )
        now = os.stat(hazards["node"])
        assert (now.st_ino, now.st_mode, now.st_rdev) == (node.st_ino, node.st_mode, node.st_rdev)


# --- faults ---------------------------------------------------------------------------------

_LIMITED = """
import resource, sys
limit = int(sys.argv[1])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
from confaudit.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _whole_or_absent(out: Path, what: str) -> None:
    leftovers = [p.name for p in out.parent.iterdir() if p.name.endswith(".part")]
    assert not leftovers, f"{what}: {leftovers} left"
    if not out.exists():
        return
    if out.suffix == ".json":
        json.loads(out.read_text())
    elif out.suffix == ".mcap":
        d = read_log(out)
        assert d.damage.chunks_lost == 0 and not d.damage.truncated, f"{what}: a damaged log"


def _fault_args(g: np.random.Generator, d: Path, log: Path) -> tuple[list[str], Path]:
    kind = str(g.choice(["record", "exposure", "audit"]))
    if kind == "record":
        out = d / "rec.mcap"
        return ["record", KS, "-o", str(out), "--steps", str(int(g.integers(100, 40_000)))], out
    if kind == "exposure":
        out = d / "e.json"
        return ["exposure", KS, "--json", str(out)], out
    out = d / "a.json"
    return ["audit", str(log), "--model", KS, "--json", str(out), "--rrd", str(d / "a.rrd")], out


def test_a_file_size_limit_leaves_whole_outputs_or_none(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    log, _ = _sources(Path(tmp_path_factory.getbasetemp()) / "fuzz-outputs-src")
    g = rng(42)
    for case in range(cases(5)):
        d = Path(tmp_path_factory.mktemp("fsize"))
        args, out = _fault_args(g, d, log)
        limit = int(g.choice([0, 1, 512, 4096, int(g.integers(1, 1 << 20))]))
        proc = subprocess.run(
            [sys.executable, "-c", _LIMITED, str(limit), *args],
            capture_output=True,
            text=True,
            timeout=300,
            cwd=d,
        )
        what = f"case {case}: RLIMIT_FSIZE {limit}: confaudit {' '.join(args)}"
        assert proc.returncode in (0, 2), f"{what}: exit {proc.returncode}\n{proc.stderr[-2000:]}"
        assert "Traceback" not in proc.stderr, f"{what}\n{proc.stderr[-2000:]}"
        if proc.returncode == 2:
            assert len(proc.stderr.splitlines()) == 1, f"{what}\n{proc.stderr}"
            assert not out.exists(), f"{what}: refused, but {out.name} is there"
        _whole_or_absent(out, what)


def test_a_signal_during_a_write_leaves_whole_outputs_or_none(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    log, _ = _sources(Path(tmp_path_factory.getbasetemp()) / "fuzz-outputs-src")
    g = rng(43)
    for case in range(cases(6)):
        d = Path(tmp_path_factory.mktemp("signal"))
        args, out = _fault_args(g, d, log)
        sig = signal.SIGINT if g.random() < 0.5 else signal.SIGTERM
        delay = float(g.uniform(0.0, 0.5))
        proc = subprocess.Popen(
            [sys.executable, "-m", "confaudit", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=d,
        )
        # the signal comes while the output is being written (its temporary file is
        # there), or once the command has finished
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if [p for p in d.iterdir() if p.name.endswith(".part")]:
                break
            time.sleep(0.01)
        time.sleep(delay)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        what = f"case {case}: {sig.name} after {delay:.2f} s: confaudit {' '.join(args)}"
        # -sig: the signal came as the interpreter exited, after the command had put its
        # default handlers back; what it wrote must still be whole
        assert proc.returncode in (0, 2, 128 + sig, -sig), (
            f"{what}: exit {proc.returncode}\n{err[-2000:]}"
        )
        assert "Traceback" not in err, f"{what}\n{err[-2000:]}"
        _whole_or_absent(out, what)
