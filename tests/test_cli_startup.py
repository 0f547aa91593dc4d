"""The command line starts fast: only the chosen command's module (and its libraries) load."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from confaudit.cli import COMMANDS, build_parser, main

#: Fresh interpreters in subprocesses: part of the whole suite, not of the quick run.
pytestmark = pytest.mark.slow

HEAVY = ("numba", "scipy", "cvxpy", "mcap", "matplotlib", "rerun", "dask", "filterpy")


def _loaded_after(code: str) -> set[str]:
    probe = f"import sys\n{code}\nprint(' '.join(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_top_level_help_imports_nothing_heavy() -> None:
    assert _loaded_after("from confaudit.cli import build_parser; build_parser('')") == set()


@pytest.mark.parametrize("command", ["check", "audit"])
def test_parsing_a_command_imports_nothing_heavy(command: str) -> None:
    assert (
        _loaded_after(f"from confaudit.cli import build_parser; build_parser({command!r})") == set()
    )


def test_every_available_command_has_help(capsys) -> None:
    parser = build_parser()
    choices = parser._subparsers._group_actions[0].choices  # type: ignore[union-attr]
    assert set(choices) <= set(COMMANDS)
    for name in choices:
        with pytest.raises(SystemExit) as info:
            main([name, "--help"])
        assert info.value.code == 0
        assert name in capsys.readouterr().out


#: Never loaded by an audit of an MCAP log of a few thousand samples: the other formats'
#: readers, the log writers, the report's and the viewer's libraries, numba (the kernels
#: run interpreted), the parts of scipy the audit does not call.
NOT_FOR_A_SMALL_AUDIT = (
    "numba",
    "rerun",
    "cvxpy",
    "pandas",
    "matplotlib",
    "mcap_ros2",
    "rosbags",
    "pyulog",
    "dask",
    "filterpy",
    "sqlite3",
    "scipy.signal",
    "scipy.optimize",
    "scipy.stats",
    "scipy.io",
    "confaudit.logs.rosbag",
    "confaudit.logs.rosbag1_walk",
    "confaudit.logs.rosbag2_db3",
    "confaudit.logs.write",
    "confaudit.logs.mcapwriter",
    "confaudit.workflows.record",
    "confaudit.outputs.report",
)


@pytest.mark.parametrize("encoding", ["protobuf", "ros2", "json"])
def test_a_small_mcap_audit_loads_only_what_it_needs(tmp_path, encoding: str) -> None:
    log = tmp_path / "small.mcap"
    argv = ["record", "three-tank-KS.toml", "-o", str(log), "--steps", "2000"]
    assert main([*argv, "--encoding", encoding]) == 0
    probe = (
        "import sys\nfrom confaudit.cli import main\n"
        f"status = main(['audit', {str(log)!r}, '--json', {str(tmp_path / 'a.json')!r}])\n"
        "print(status, ' '.join(sorted(sys.modules)))"
    )
    env = {k: v for k, v in os.environ.items() if k != "CONFAUDIT_KERNELS"}
    env["HOME"] = env["XDG_CACHE_HOME"] = str(tmp_path)  # no kernels built: interpreted
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, env=env
    )
    status, loaded = out.stdout.strip().splitlines()[-1].split(" ", 1)
    modules = set(loaded.split())
    assert status == "0"
    assert {"confaudit.audit.core", "scipy.linalg"} <= modules  # it did audit
    # a ROS 2 log's message definitions are parsed by rosbags' type system
    never = [n for n in NOT_FOR_A_SMALL_AUDIT if not (encoding == "ros2" and n == "rosbags")]
    found = {m for m in modules for n in never if m == n or m.startswith(n + ".")}
    assert found == set()


def test_the_bag_sniffers_magic_is_the_readers() -> None:
    from confaudit.logs import rosbag1_walk, rosbag2_db3
    from confaudit.logs.sources import rosbags

    assert rosbags.ROS1_MAGIC == rosbag1_walk.MAGIC
    assert rosbags.SQLITE_MAGIC == rosbag2_db3.SQLITE_MAGIC
