"""A pip user's first run, and the start-up after the README's set-up.

Measured on a plain (non-editable) ``pip install`` of the project into a fresh venv, with
empty caches (``HOME``, ``XDG_CACHE_HOME`` and ``NUMBA_CACHE_DIR`` pointed at new
temporary folders), each command a child process timed from outside (wall time, and the
child's CPU time from ``os.wait4``):

* **cold** -- the first ``confaudit audit LOG --json OUT`` of a small log (``--steps``
  samples of K_S, recorded by that install): nothing compiled, nothing cached;
* **warm** -- the same audit again (median of ``--runs``), the caches as the first left them;
* **built** -- ``confaudit kernels --build`` (timed), then the same audit (median),
  interleaved run by run with the same audit under ``CONFAUDIT_KERNELS=jit`` (the
  compiled kernels from the first call: the baseline of the same run);
* **deprecation** -- ``python -W error::DeprecationWarning -W error::PendingDeprecationWarning
  -m confaudit audit LOG --model three-tank-KS.toml --json OUT`` in the fresh venv, cold;
* **set-up** -- after the README's set-up (``make``: the editable ``.venv`` and
  ``confaudit kernels --build``), the same small audit with that ``.venv`` against a
  baseline installation (``--baseline``, e.g. an older checkout's ``.venv``), interleaved
  run by run so that the load weighs on both alike; the load average is printed.

Targets (item 3 of the kernels' issue), each printed with met / NOT met on the wall time
and on the CPU time (on a shared machine the wall time is inflated by the others' load,
printed beside it): cold <= 10 s, warm <= 1.0 s, built (after ``confaudit kernels
--build``) no slower than the 0.72 s the set-up's small audit took with the kernels
compiled ahead of time, and the set-up's audit no slower than the baseline's; no
deprecation warning.

    python bench/bench_firstrun.py [--venv DIR] [--dev-venv .venv] [--baseline OTHER/.venv]
                                   [--baseline-src OTHER/src] [--steps 2000] [--runs 5] [--demo]

Run it in the environment ``make`` ran in (the same ``HOME``: the set-up's kernel stamp is
under ``$XDG_CACHE_HOME/confaudit``).

``--venv`` reuses (or keeps) the fresh venv in DIR (default: built in a temporary folder
and deleted; building it takes a few minutes, pip's cache helps); ``--demo`` also times a
cold ``confaudit demo --quick`` there.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGET_COLD = 10.0
TARGET_WARM = 1.0
#: The small audit after the README's set-up with the kernels compiled ahead of time
#: (numba's ``pycc``), 0.63-0.72 s on the development machine when quiet.
TARGET_BUILT = 0.72


def timed(argv: list[str], env: dict[str, str], cwd: Path) -> tuple[float, float, str]:
    """Wall seconds, the child's CPU seconds (user + system), its stderr; exit 0 or raise."""
    with tempfile.TemporaryFile() as err:
        began = time.perf_counter()
        proc = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - began
        proc.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        text = err.read().decode(errors="replace")
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)}: exit {proc.returncode}\n{text[-2000:]}")
    return wall, usage.ru_utime + usage.ru_stime, text


def fresh_venv(folder: Path) -> Path:
    """``folder`` as a venv with the project pip-installed (not editable), built once."""
    python = folder / "bin" / "python"
    if (folder / ".bench-installed").exists():
        return folder
    began = time.perf_counter()
    subprocess.run([sys.executable, "-m", "venv", "--clear", str(folder)], check=True)
    subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--no-input", str(REPO)],
        check=True,
        env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"},
    )
    (folder / ".bench-installed").touch()
    print(f"fresh venv: pip install {REPO} into {folder} in {time.perf_counter() - began:.0f} s")
    return folder


def empty_caches(root: Path) -> dict[str, str]:
    """The environment of a user whose caches are empty (new folders under ``root``)."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "CONFAUDIT_KERNELS", "NUMBA_CACHE_DIR")
    }
    for name in ("HOME", "XDG_CACHE_HOME", "NUMBA_CACHE_DIR"):
        path = Path(tempfile.mkdtemp(prefix=f"{name.lower()}-", dir=root))
        env[name] = str(path)
    return env


def say(label: str, wall: float, cpu: float, target: float | None = None) -> None:
    verdict = ""
    if target is not None:
        on_wall = "met" if wall <= target else "NOT met"
        on_cpu = "met" if cpu <= target else "NOT met"
        verdict = f"   target <= {target:g} s: wall {on_wall}, CPU {on_cpu}"
    print(f"  {label:<44} {wall:6.2f} s wall {cpu:6.2f} s CPU{verdict}")


def medians(runs: list[tuple[float, float]]) -> tuple[float, float]:
    return statistics.median(w for w, _ in runs), statistics.median(c for _, c in runs)


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--venv", type=Path, help="the fresh venv's folder (kept; reused if built)")
    ap.add_argument("--dev-venv", type=Path, default=REPO / ".venv", help="the README's .venv")
    ap.add_argument("--baseline", type=Path, help="another installation's venv to compare with")
    ap.add_argument(
        "--baseline-src", type=Path, help="sources the baseline venv runs (its PYTHONPATH)"
    )
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--demo", action="store_true", help="also a cold `demo --quick`")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        venv = fresh_venv(args.venv or tmp / "venv")
        exe = str(venv / "bin" / "confaudit")
        env = empty_caches(tmp)
        log = tmp / "small.mcap"
        out = str(tmp / "out.json")
        record = [exe, "record", "three-tank-KS.toml", "--steps", str(args.steps), "-o", str(log)]
        wall, cpu, _ = timed(record, env, tmp)
        audit = [exe, "audit", str(log), "--json", out, "--force"]
        version = subprocess.run(
            [exe, "--version"], env=env, capture_output=True, text=True, check=True
        ).stdout.strip()
        print(f"plain pip install, empty caches; {load()}")
        print(f"  --version says: {version.splitlines()[-1]}")
        say(f"record --steps {args.steps} (first command)", wall, cpu)
        wall, cpu, err = timed(audit, env, tmp)
        say(f"cold: first audit of {args.steps} samples", wall, cpu, TARGET_COLD)
        if err.strip():
            print(f"    its stderr: {err.strip()}")
        warm = [timed(audit, env, tmp)[:2] for _ in range(args.runs)]
        say(f"warm: the audit again (median of {args.runs})", *medians(warm), TARGET_WARM)
        print(f"    {load()}")
        deprecation = [
            str(venv / "bin" / "python"),
            "-W",
            "error::DeprecationWarning",
            "-W",
            "error::PendingDeprecationWarning",
            "-m",
            "confaudit",
            "audit",
            str(log),
            "--model",
            "three-tank-KS.toml",
            "--json",
            out,
            "--force",
        ]
        wall, cpu, err = timed(deprecation, empty_caches(tmp), tmp)
        clean = "clean" if "Warning" not in err else f"WARNED: {err.strip()[-300:]}"
        print(f"  audit under -W error::(Pending)DeprecationWarning, cold: {clean}")
        wall, cpu, _ = timed([exe, "kernels", "--build"], env, tmp)
        say("confaudit kernels --build", wall, cpu)
        jit_env = {**env, "CONFAUDIT_KERNELS": "jit"}
        timed(audit, jit_env, tmp)  # loads what the build cached
        built: list[tuple[float, float]] = []
        compiled: list[tuple[float, float]] = []
        before = load()
        for _ in range(args.runs):
            built.append(timed(audit, env, tmp)[:2])
            compiled.append(timed(audit, jit_env, tmp)[:2])
        print(f"  after the build, interleaved; before: {before}, after: {load()}")
        say(f"built: the audit (median of {args.runs})", *medians(built), TARGET_BUILT)
        say("  the same, compiled from the first call (jit)", *medians(compiled))
        if args.demo:
            demo = [exe, "demo", "--quick", "--out", str(tmp / "demo")]
            wall, cpu, _ = timed(demo, empty_caches(tmp), tmp)
            say("cold: demo --quick", wall, cpu)
        setup(args, log, tmp)


def setup(args: argparse.Namespace, log: Path, tmp: Path) -> None:
    """The README's set-up against the baseline, interleaved."""
    dev = args.dev_venv / "bin" / "confaudit"
    if not dev.exists():
        print(f"no {args.dev_venv} (run make): the set-up's start-up not measured")
        return
    envs = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "CONFAUDIT_KERNELS")}
    venvs = {"this set-up": dev}
    if args.baseline is not None:
        venvs["baseline"] = args.baseline / "bin" / "confaudit"
    env_of = dict.fromkeys(venvs, envs)
    if args.baseline_src is not None:
        env_of["baseline"] = {**envs, "PYTHONPATH": str(args.baseline_src)}
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in venvs}
    for name, exe in venvs.items():  # a warm-up each, and how it runs its kernels
        timed(
            [str(exe), "audit", str(log), "--json", str(tmp / "s.json"), "--force"],
            env_of[name],
            tmp,
        )
        said = subprocess.run(
            [str(exe), "--version"], env=env_of[name], capture_output=True, text=True, check=True
        ).stdout.strip()
        print(f"  {name}: {exe}: {said.splitlines()[-1]}")
    before = load()
    for _ in range(args.runs):
        for name, exe in venvs.items():
            argv = [str(exe), "audit", str(log), "--json", str(tmp / "s.json"), "--force"]
            times[name].append(timed(argv, env_of[name], tmp)[:2])
    print(
        f"after the README's set-up ({args.dev_venv}), interleaved; before: {before}, after: {load()}"
    )
    medians = {n: statistics.median(w for w, _ in t) for n, t in times.items()}
    for name, t in times.items():
        spread = f"{min(w for w, _ in t):.2f}-{max(w for w, _ in t):.2f} s"
        say(
            f"{name}: small audit (median; {spread})",
            medians[name],
            statistics.median(c for _, c in t),
        )
    if "baseline" in medians:
        ratio = medians["this set-up"] / medians["baseline"]
        met = "met" if ratio <= 1.0 else "NOT met"
        print(f"  this set-up / baseline: {ratio:.2f} (target <= 1: {met})")


if __name__ == "__main__":
    main()
